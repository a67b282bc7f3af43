// Rank balancing: at a rebuild, when due, the slab layers move between the ranks so that each holds about the same
// load (particles, list entries, or measured compute time: time_weight).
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
  double sum = 0;
  for (const auto& c : comm::all_gather(comm_, {bal_cost_})) {
    if (!(c[0] > 0)) return 1024;  // no measure yet (or none positive): all ranks alike
    sum += c[0];
  }
  return static_cast<std::uint32_t>(std::clamp(std::lround(1024.0 * bal_cost_ * size_ / sum), 256L, 4096L));
}

void Engine::rebalance_slabs() {
  // by time, also at the second rebuild: the first interval measured is enough to see unequal cores
  if (sc_.balance && size_ > 1 &&
      (rebuilds_ % sc_.balance_every == 0 || (sc_.balance_by_time && rebuilds_ == 1))) {
    double before = 1, after = 1;
    // load per particle: 1 + its list entries at the last build (the lists are in the current storage order)
    std::vector<std::uint32_t> load;
    if (sc_.balance_by_work && nl_.offset.size() == p_.nlocal + 1) {
      load.resize(p_.nlocal);
      for (std::size_t i = 0; i < p_.nlocal; ++i) load[i] = 1 + nl_.offset[i + 1] - nl_.offset[i];
    }
    if (sc_.balance_by_time) {
      const std::uint32_t q = time_weight(load);
      for (auto& w : load) w *= q;
    }
    const std::uint32_t* w = load.empty() ? nullptr : load.data();
    const bool moved = slab_.rebalance(p_, sc_.balance_threshold, &before, &after, w);
    if (moved) {
      ++rebalances_;
      if (rank_ == 0 && !opt_.quiet && opt_.hooks.verbose_balance)
        std::fprintf(stderr, "rebalance: %s max/avg %.3f -> %.3f\n",
                     sc_.balance_by_time ? "time" : w ? "work" : "particles", before, after);
    }
    if (imbalance_first_ < 0) imbalance_first_ = before;
    imbalance_last_ = after;
  }
}

}  // namespace granular::detail
