#include "comm/exchange.hpp"


#include "comm/collective.hpp"

namespace granular::comm {

void redistribute(MPI_Comm comm, Particles& p, const std::vector<int>& dest) {
  int size = 1;
  MPI_Comm_size(comm, &size);
  const std::size_t rl = record_len(p.dim);
  std::vector<int> scount(size, 0), rcount(size, 0);
  for (std::size_t i = 0; i < p.nlocal; ++i) scount[dest[i]] += static_cast<int>(rl);
  check_mpi(MPI_Alltoall(scount.data(), 1, MPI_INT, rcount.data(), 1, MPI_INT, comm), "redistribute counts");
  std::vector<int> sdisp(size, 0), rdisp(size, 0);
  for (int r = 1; r < size; ++r) {
    sdisp[r] = sdisp[r - 1] + scount[r - 1];
    rdisp[r] = rdisp[r - 1] + rcount[r - 1];
  }
  const std::size_t stotal = static_cast<std::size_t>(sdisp[size - 1]) + scount[size - 1];
  const std::size_t rtotal = static_cast<std::size_t>(rdisp[size - 1]) + rcount[size - 1];
  std::vector<double> sbuf(stotal), rbuf(rtotal);
  std::vector<int> fill(sdisp);
  for (std::size_t i = 0; i < p.nlocal; ++i) {
    pack_record(p, i, &sbuf[fill[dest[i]]]);
    fill[dest[i]] += static_cast<int>(rl);
  }
  check_mpi(MPI_Alltoallv(sbuf.data(), scount.data(), sdisp.data(), MPI_DOUBLE, rbuf.data(), rcount.data(),
                          rdisp.data(), MPI_DOUBLE, comm),
            "redistribute");
  const std::size_t n = rtotal / rl;
  p.nghost = 0;
  p.nlocal = 0;
  p.reserve_total(n);
  for (std::size_t i = 0; i < n; ++i) unpack_record(p, i, &rbuf[i * rl]);
  p.nlocal = n;
}

}  // namespace granular::comm
