#include "comm/collective.hpp"


namespace granular::comm {

void check_mpi(int rc, const char* what) {
  if (rc != MPI_SUCCESS) {
    char msg[MPI_MAX_ERROR_STRING];
    int len = 0;
    MPI_Error_string(rc, msg, &len);
    throw IOError(std::string("MPI call failed in ") + what + ": " + std::string(msg, len));
  }
}

void agree(MPI_Comm comm, const Error* local) {
  int rank = 0;
  MPI_Comm_rank(comm, &rank);
  // encode (code, rank) so that MIN picks the lowest code, then the lowest rank
  int size = 1;
  MPI_Comm_size(comm, &size);
  long key = local ? static_cast<long>(local->code) * size + rank : 0x7fffffffL;
  long best = 0;
  check_mpi(MPI_Allreduce(&key, &best, 1, MPI_LONG, MPI_MIN, comm), "agree");
  if (best == 0x7fffffffL) return;
  int code = static_cast<int>(best / size);
  int root = static_cast<int>(best % size);
  std::string msg = local && rank == root ? std::string(local->what()) : std::string();
  int len = static_cast<int>(msg.size());
  MPI_Bcast(&len, 1, MPI_INT, root, comm);
  msg.resize(len);
  MPI_Bcast(msg.data(), len, MPI_CHAR, root, comm);
  throw Error(code, msg);
}

double ExactAccumulator::global(MPI_Comm comm) const {
  int size = 1;
  MPI_Comm_size(comm, &size);
  int bad = overflow ? 1 : 0, anybad = 0;
  check_mpi(MPI_Allreduce(&bad, &anybad, 1, MPI_INT, MPI_MAX, comm), "exact_sum");
  if (anybad) throw UnstableError("a value of 2^40 or more (or not finite) entered an exact sum");
  std::vector<int128> all(size);
  check_mpi(MPI_Allgather(&acc, sizeof(int128), MPI_BYTE, all.data(), sizeof(int128), MPI_BYTE, comm),
            "exact_sum");
  int128 total = 0;
  for (auto t : all) total += t;  // integer addition: associative, so every rank gets the same bits
  return fixed::to_double(total);
}

double exact_sum(MPI_Comm comm, const double* terms, std::size_t n) {
  ExactAccumulator a;
  for (std::size_t i = 0; i < n; ++i) a.add(terms[i]);
  return a.global(comm);
}

void exact_sums(MPI_Comm comm, const std::vector<const double*>& terms, std::size_t n, double* sums) {
  for (std::size_t k = 0; k < terms.size(); ++k) sums[k] = exact_sum(comm, terms[k], n);
}

std::int64_t exscan(MPI_Comm comm, std::int64_t mine, std::int64_t* total) {
  std::int64_t off = 0;
  int rank = 0;
  MPI_Comm_rank(comm, &rank);
  check_mpi(MPI_Exscan(&mine, &off, 1, MPI_INT64_T, MPI_SUM, comm), "exscan");
  if (rank == 0) off = 0;  // MPI_Exscan leaves rank 0's result undefined
  if (total) check_mpi(MPI_Allreduce(&mine, total, 1, MPI_INT64_T, MPI_SUM, comm), "exscan total");
  return off;
}

std::vector<std::vector<double>> all_gather(MPI_Comm comm, const std::vector<double>& mine) {
  int size = 1;
  MPI_Comm_size(comm, &size);
  const int n = static_cast<int>(mine.size());
  std::vector<int> counts(static_cast<std::size_t>(size)), displs(static_cast<std::size_t>(size) + 1, 0);
  check_mpi(MPI_Allgather(&n, 1, MPI_INT, counts.data(), 1, MPI_INT, comm), "all_gather counts");
  for (int r = 0; r < size; ++r) displs[static_cast<std::size_t>(r) + 1] = displs[static_cast<std::size_t>(r)] + counts[static_cast<std::size_t>(r)];
  std::vector<double> flat(static_cast<std::size_t>(displs.back()));
  check_mpi(MPI_Allgatherv(mine.data(), n, MPI_DOUBLE, flat.data(), counts.data(), displs.data(), MPI_DOUBLE, comm),
            "all_gather");
  std::vector<std::vector<double>> out(static_cast<std::size_t>(size));
  for (int r = 0; r < size; ++r)
    out[static_cast<std::size_t>(r)].assign(flat.begin() + displs[static_cast<std::size_t>(r)], flat.begin() + displs[static_cast<std::size_t>(r) + 1]);
  return out;
}

namespace {
MPI_Op mpi_op(Reduce op) { return op == Reduce::Min ? MPI_MIN : op == Reduce::Max ? MPI_MAX : MPI_SUM; }
// in place; one rank: no call
void reduce_in_place(MPI_Comm comm, void* values, int n, MPI_Datatype type, Reduce op) {
  int size = 1;
  MPI_Comm_size(comm, &size);
  if (size > 1) check_mpi(MPI_Allreduce(MPI_IN_PLACE, values, n, type, mpi_op(op), comm), "all_reduce");
}
}  // namespace

void all_reduce(MPI_Comm comm, double* values, int n, Reduce op) { reduce_in_place(comm, values, n, MPI_DOUBLE, op); }
void all_reduce(MPI_Comm comm, std::int64_t* values, int n, Reduce op) {
  reduce_in_place(comm, values, n, MPI_INT64_T, op);
}
void all_reduce(MPI_Comm comm, std::uint64_t* values, int n, Reduce op) {
  reduce_in_place(comm, values, n, MPI_UINT64_T, op);
}
void all_reduce(MPI_Comm comm, int* values, int n, Reduce op) { reduce_in_place(comm, values, n, MPI_INT, op); }


}  // namespace granular::comm
