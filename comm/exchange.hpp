// General particle redistribution (MPI_Alltoallv): used at start-up, on restart, at neighbour rebuilds (migration)
// and when slab boundaries move. Neighbour-only exchange would be cheaper at thousands of ranks; the counts
// exchange here is one MPI_Alltoall of P ints per rebuild (see docs/SCALING.md).
#pragma once
#include <mpi.h>

#include <cstring>
#include <vector>

#include "kernels/particles.hpp"

namespace granular::comm {

// One particle travels as a packed record of doubles: id (bit-cast), then x, v, a for each used dimension
// (redistribute and Slab::migrate).
inline std::size_t record_len(int dim) { return 1 + 3 * static_cast<std::size_t>(dim); }
inline void pack_record(const Particles& p, std::size_t i, double* r) {
  const int d = p.dim;
  std::memcpy(&r[0], &p.id[i], sizeof(double));
  for (int k = 0; k < d; ++k) {
    r[1 + k] = p.x[k][i];
    r[1 + d + k] = p.v[k][i];
    r[1 + 2 * d + k] = p.a[k][i];
  }
}
inline void unpack_record(Particles& p, std::size_t i, const double* r) {
  const int d = p.dim;
  std::memcpy(&p.id[i], &r[0], sizeof(double));
  for (int k = 0; k < d; ++k) {
    p.x[k][i] = r[1 + k];
    p.v[k][i] = r[1 + d + k];
    p.a[k][i] = r[1 + 2 * d + k];
  }
}

// Sends owned particle i (i < p.nlocal) to rank dest[i]; afterwards p holds exactly the particles sent to this rank
// (nlocal updated, nghost = 0), in order of source rank, then source order. Carries id, x, v, a.
void redistribute(MPI_Comm comm, Particles& p, const std::vector<int>& dest);

}  // namespace granular::comm
