// Collective helpers: exact (decomposition-independent) sums, error agreement, 64-bit prefix sums.
#pragma once
#include <mpi.h>

#include <cstdint>
#include <string>
#include <vector>

#include "kernels/errors.hpp"
#include "kernels/fixed_point.hpp"

namespace granular::comm {

using fixed::int128;
using fixed::uint128;

// Aborts with a message if an MPI call failed (MPI_ERRORS_RETURN is set on the world communicator at start).
void check_mpi(int rc, const char* what);

// Agreement on failure: every rank calls it after a phase that may have failed on some ranks only.
// If any rank passes a non-null error, all ranks throw an Error with the lowest exit code seen and the message of
// the lowest failing rank; otherwise it returns. One Allreduce in the good case.
void agree(MPI_Comm comm, const Error* local);

// Exact global sum of doubles: each term is converted to 128-bit fixed point (2^-60 units) and the integers are
// summed, so the result does not depend on the order or on how the terms are split over ranks.
// |terms| must stay below 2^40 (checked: throws UnstableError).
double exact_sum(MPI_Comm comm, const double* terms, std::size_t n);
// Same for several independent sums at once (sums[k] over terms[k][i]).
void exact_sums(MPI_Comm comm, const std::vector<const double*>& terms, std::size_t n, double* sums);
// Local part of exact_sum, for callers that combine their own terms (e.g. squares formed on the fly).
struct ExactAccumulator {
  int128 acc = 0;
  bool overflow = false;
  void add(double x) { acc += fixed::from_double(x, overflow); }  // (inline: it runs once per particle)
  // another partial sum (a thread's): integer addition, so the total does not depend on how terms were split
  void merge(const ExactAccumulator& o) {
    acc += o.acc;
    overflow = overflow || o.overflow;
  }
  double global(MPI_Comm comm) const;  // collective
};

// Every rank's vector (of any length), in rank order, on every rank.
std::vector<std::vector<double>> all_gather(MPI_Comm comm, const std::vector<double>& mine);
// Element-wise min, max or sum over the ranks, in place (every rank the same length; one rank: no call). For the
// values a run reduces outside the exact sums: the step's decision, counts, extremes, timers.
enum class Reduce { Min, Max, Sum };
void all_reduce(MPI_Comm comm, double* values, int n, Reduce op);
void all_reduce(MPI_Comm comm, std::int64_t* values, int n, Reduce op);
void all_reduce(MPI_Comm comm, std::uint64_t* values, int n, Reduce op);
void all_reduce(MPI_Comm comm, int* values, int n, Reduce op);
template <class T>
T all_reduced(MPI_Comm comm, T value, Reduce op) {
  all_reduce(comm, &value, 1, op);
  return value;
}

// Exclusive prefix sum of a 64-bit count (offset of this rank's block) and the total.
std::int64_t exscan(MPI_Comm comm, std::int64_t mine, std::int64_t* total);

}  // namespace granular::comm
