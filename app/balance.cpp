// Rank balancing by time (balance.by = time): each rank's weight per unit of load from its measured compute time.
#include "app/engine.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <vector>

namespace granular::detail {

// balance.by = time: this rank's weight per unit of load, in 1/1024ths of the ranks' mean: its compute seconds
// (force + neighbor + integrate: no waits, no analysis or output) per unit of load since the last check, smoothed
// over checks (the mean of the new measure and the old weight's), so that a rank on a core that runs slower, or is
// shared, gets fewer layers. The first check has no measure: every rank 1024. The same on every rank (one Allgather,
// summed in rank order); the bits do not depend on it (the split never changes them).
std::uint32_t Engine::time_weight(const std::vector<std::uint32_t>& load) {
  const double busy = tm_.t[kForce] + tm_.t[kNeighbor] + tm_.t[kIntegrate];
  if (bal_busy0_ >= 0) {
    double L = 0;
    for (std::uint32_t w : load) L += w;
    const double c = (busy - bal_busy0_) * test_slow_ / std::max(L, 1.0);
    bal_cost_ = bal_cost_ < 0 ? c : 0.5 * (bal_cost_ + c);
  }
  bal_busy0_ = busy;
  std::vector<double> all(static_cast<std::size_t>(size_));
  comm::check_mpi(MPI_Allgather(&bal_cost_, 1, MPI_DOUBLE, all.data(), 1, MPI_DOUBLE, comm_), "balance by time");
  double sum = 0;
  for (double c : all) {
    if (!(c > 0)) return 1024;  // no measure yet (or none positive): all ranks alike
    sum += c;
  }
  return static_cast<std::uint32_t>(std::clamp(std::lround(1024.0 * bal_cost_ * size_ / sum), 256L, 4096L));
}

}  // namespace granular::detail
