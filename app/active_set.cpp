// The active set: the blocks of cells that are the unit of every task (cut_blocks, find_block_deps) and the wake
// buckets of the particles that cannot touch anything yet (wake, the sleepers' drift, catch_up).
#include "app/engine.hpp"

#include <omp.h>

#include <algorithm>
#include <cstdint>
#include <type_traits>
#include <utility>
#include <vector>

#include "kernels/task_loop.hpp"

namespace granular::detail {

namespace {

// Cuts positions [0, n) into T consecutive parts of about equal total weight(q): cuts[t] is the first position
// whose weight before it reaches total * t / T (by count when every weight is 0); cuts[0] = 0, cuts[T] = n.
// On the threads: the sums of fixed blocks in parallel, then each cut found in its block (the same cuts as one
// pass from the start).
template <class Weight>
std::vector<std::size_t> weighted_cuts(std::size_t n, Weight weight, std::size_t T) {
  std::vector<std::size_t> cuts(T + 1, n);
  cuts[0] = 0;
  if (T <= 1) return cuts;
  const std::size_t B = std::max<std::size_t>(64 * static_cast<std::size_t>(loop_threads()), T);
  std::vector<std::uint64_t> before(B + 1, 0);  // weight before block c's first position, after the prefix sum
  auto block = [&](std::size_t c) { return n * c / B; };
  task_ranges(B, [&](std::size_t c0, std::size_t c1) {
    for (std::size_t c = c0; c < c1; ++c) {
      std::uint64_t sum = 0;
      for (std::size_t q = block(c); q < block(c + 1); ++q) sum += weight(q);
      before[c + 1] = sum;
    }
  });
  for (std::size_t c = 0; c < B; ++c) before[c + 1] += before[c];
  const std::uint64_t total = before[B];
  // q reaches cut t when (weight before q) T >= total t (by count: q T >= n t); the least such q < n
  auto reached = [&](std::uint64_t acc, std::size_t q, std::size_t t) {
    return total > 0 ? acc * T >= total * t : q * T >= n * t;
  };
  std::size_t c = 0;
  for (std::size_t t = 1; t < T; ++t) {
    while (c + 1 < B && !reached(before[c + 1], block(c + 1), t)) ++c;  // the cut is in block c or at its end
    std::uint64_t acc = before[c];
    std::size_t q = block(c);
    while (q < n && !reached(acc, q, t)) acc += weight(q++);
    cuts[t] = q;
  }
  return cuts;
}

}  // namespace

// Drifts the sleeping particles of buckets [k0, k1) from idle_step_ to step, block by block.
void Engine::drift_buckets(int k0, int k1, std::int64_t step) {
  const std::int64_t steps = step - idle_step_;
  if (steps <= 0) return;
  Scoped s(tm_, kIntegrate);
  for_blocks([&](int b) {
    if (sc_.dim == 3) drift_block<3>(b, k0, k1, steps);
    else drift_block<2>(b, k0, k1, steps);
  });
}

template <int D>
void Engine::drift_block(int b, int k0, int k1, std::int64_t steps) {
  double* x[3] = {p_.x[0].data(), p_.x[1].data(), p_.x[2].data()};
  const double* v[3] = {p_.v[0].data(), p_.v[1].data(), p_.v[2].data()};
  in_block(b, k0, k1, [&](auto at, std::size_t i0, std::size_t i1) { drift_idle<D>(x, v, at, i0, i1, steps, sc_.dt, sc_.L); });
}
template void Engine::drift_block<2>(int, int, int, std::int64_t);  // (the step graph drifts woken buckets too)
template void Engine::drift_block<3>(int, int, int, std::int64_t);

void Engine::catch_up(std::int64_t step) {
  drift_buckets(wake_, kWakeBuckets + 1, step);
  idle_step_ = step;
}

int Engine::wake() {
  const int old = wake_;
  while (wake_ < kWakeBuckets && moved_bound_ >= wake_h_ * wake_) ++wake_;
  return old;
}

// The blocks of the interval that starts at this rebuild (see set_blocks). Interior segments: consecutive interior
// particles (cell order), about sc_.task_block each and at least one per thread, balanced by the work each particle is
// expected to need until the next rebuild: 1 + its list entries per step while awake, and bucket k is awake for
// about (K - k) / K of the interval (the displacement bound grows about linearly to K h); each segment then stored
// sorted by bucket (key: segment, bucket). Boundary groups: each send range cut by count into groups of about
// sc_.task_block, each an index list sorted by bucket. wake_key holds each particle's bucket on entry (then the
// interior ones' keys are spent; the boundary ones' stay, for the refresh order).
void Engine::cut_blocks(std::vector<std::uint16_t>& wake_key, bool accel_live) {
  const std::size_t n = p_.nlocal, blk = static_cast<std::size_t>(sc_.task_block);
  const std::size_t m = in_e_ - in_b_, nl = in_b_, nr = n - in_e_;
  auto count = [&](std::size_t k, std::size_t lo, std::size_t hi) {
    return static_cast<int>(std::clamp((k + blk - 1) / blk, lo, hi));
  };
  const int gl = count(nl, nl > 0 ? 1 : 0, 1024), gr = count(nr, nr > 0 ? 1 : 0, 1024);  // none for an empty range
  set_blocks(count(m, static_cast<std::size_t>(threads_), 2048), gl + gr);
  {
    const std::uint32_t* off = nl_.offset.data();
    const auto cuts = weighted_cuts(
        m,
        [&](std::size_t q) {
          const std::size_t i = in_b_ + q;
          return static_cast<std::uint64_t>(kWakeBuckets - wake_key[i]) * (1u + off[i + 1] - off[i]);
        },
        static_cast<std::size_t>(nseg_));
    task_loop(nseg_ - 1, [&](int s1) {  // (segment 0 keeps its keys)
      const int seg = s1 + 1;
      for (std::size_t i = in_b_ + cuts[seg]; i < in_b_ + cuts[seg + 1]; ++i)
        wake_key[i] = static_cast<std::uint16_t>(wake_key[i] + seg * (kWakeBuckets + 1));
    });
  }
  partition_by_key(p_, nl_, in_b_, in_e_, wake_key.data(), nseg_ * (kWakeBuckets + 1), in_start_.data(),
                   sort_order_, sort_scratch_, accel_live);
  // the sort's scratch is spent until the next rebuild: not held through the steps and checkpoints (peak memory)
  std::vector<double>().swap(sort_scratch_);
  std::vector<std::uint32_t>().swap(sort_order_);
  // the boundary particles (not permuted) by (group, bucket): a stable counting sort of [0, in_b_) then [in_e_, n)
  const std::size_t K1 = kWakeBuckets + 1, nkeys = static_cast<std::size_t>(nbg_) * K1;
  auto key = [&](std::size_t i) {
    const std::size_t g = i < in_b_ ? i * static_cast<std::size_t>(gl) / std::max<std::size_t>(nl, 1)
                                    : static_cast<std::size_t>(gl) + (i - in_e_) * static_cast<std::size_t>(gr) / std::max<std::size_t>(nr, 1);
    return g * K1 + wake_key[i];
  };
  std::size_t* starts = bnd_start_.data();
  std::fill(starts, starts + nkeys + 1, std::size_t{0});
  for (auto [b, e] : {std::pair{std::size_t{0}, in_b_}, std::pair{in_e_, n}})
    for (std::size_t i = b; i < e; ++i) ++starts[key(i) + 1];
  for (std::size_t k = 0; k < nkeys; ++k) starts[k + 1] += starts[k];
  bnd_.resize(starts[nkeys]);
  std::vector<std::size_t> fill(starts, starts + nkeys);
  for (auto [b, e] : {std::pair{std::size_t{0}, in_b_}, std::pair{in_e_, n}})
    for (std::size_t i = b; i < e; ++i) bnd_[fill[key(i)]++] = static_cast<std::uint32_t>(i);
}

// dep_ (see set_blocks): for each block, the blocks that hold its particles' owned list neighbours, itself
// included, in increasing order. Found from the lists, so it holds for any grid, decomposition and wrap.
void Engine::find_block_deps() {
  const std::size_t n = p_.nlocal;
  const int nb = blocks();
  std::vector<std::uint16_t> blk(n);
  for_blocks([&](int b) {
    in_block(b, 0, kWakeBuckets + 1, [&](auto at, std::size_t i0, std::size_t i1) {
      for (std::size_t q = i0; q < i1; ++q) blk[at(q)] = static_cast<std::uint16_t>(b);
    });
  });
  std::vector<std::vector<std::uint32_t>> deps(static_cast<std::size_t>(nb));
  const std::uint32_t* off = nl_.offset.data();
  const std::uint32_t* idx = nl_.index.data();
  for_blocks([&](int b) {
    {
      std::vector<char> seen(static_cast<std::size_t>(nb), 0);
      std::vector<std::uint32_t>& d = deps[static_cast<std::size_t>(b)];
      seen[static_cast<std::size_t>(b)] = 1;
      d.push_back(static_cast<std::uint32_t>(b));
      auto see = [&](std::uint32_t j) {
        if (j >= n) return;  // a ghost: the halo's token
        const std::uint16_t c = blk[j];
        if (!seen[c]) seen[c] = 1, d.push_back(c);
      };
      in_block(b, 0, kWakeBuckets + 1, [&](auto at, std::size_t i0, std::size_t i1) {
        if constexpr (std::is_same_v<decltype(at), Identity>) {
          // a dense run: its particles' entries are one run too (no loop per list)
          for (std::uint32_t e = off[i0]; e < off[i1]; ++e) see(idx[e]);
        } else {
          for (std::size_t q = i0; q < i1; ++q) {
            const std::size_t i = at(q);
            for (std::uint32_t e = off[i]; e < off[i + 1]; ++e) see(idx[e]);
          }
        }
      });
      std::sort(d.begin(), d.end());
    }
  });
  dep_start_[0] = 0;
  for (int b = 0; b < nb; ++b)
    dep_start_[static_cast<std::size_t>(b) + 1] = dep_start_[static_cast<std::size_t>(b)] + static_cast<std::uint32_t>(deps[static_cast<std::size_t>(b)].size());
  dep_.resize(dep_start_[static_cast<std::size_t>(nb)]);
  for (int b = 0; b < nb; ++b)
    std::copy(deps[static_cast<std::size_t>(b)].begin(), deps[static_cast<std::size_t>(b)].end(), dep_.begin() + dep_start_[static_cast<std::size_t>(b)]);
  std::fill(readers_.begin(), readers_.end(), 0);
  for (const std::uint32_t c : dep_) ++readers_[c];
}

}  // namespace granular::detail
