// The rebuild: the positions checked finite, the rank balancing, migration, the cell sort, ghosts, neighbour lists
// with their gap bounds, the blocks and wake buckets of the next interval, the sleepers put to sleep, the
// free-flight gate and the ghost refresh order.
#include "app/engine.hpp"

#include <omp.h>

#include <algorithm>
#include <cstdint>
#include <fmt/core.h>
#include <memory>
#include <vector>

#include "kernels/errors.hpp"
#include "kernels/task_loop.hpp"

namespace granular::detail {

// With neighbor.adapt_steps = n: 2 n u, u the longest step of any particle now (a global max, or the upper bound
// of it that rebuild has), within [0.02 R, neighbor.skin]. M grows by about u a step, so the lists expire after
// about n steps: as the gas cools the lists get shorter (fewer entries, fewer sleepers woken, fresher free-flight
// claims) at the same rebuild rate. The skin only decides which pairs are listed and when the lists are renewed,
// both of which change no result.
double Engine::choose_skin(double u) const {
  if (sc_.adapt_steps <= 0) return sc_.skin;
  const double s = 2.0 * static_cast<double>(sc_.adapt_steps) * u;
  return std::clamp(s, std::min(0.02 * sc_.R, sc_.skin), sc_.skin);
}

void Engine::rebuild(std::int64_t step, bool accel_live, double step2) {
  catch_up(step);
  {
    // A position changes only by the finite step of a finite velocity (the kick-drift's check), from checked
    // inputs; the cell sort would index with a non-finite one, so every rebuild makes sure first.
    const double* x[3] = {p_.x[0].data(), p_.x[1].data(), p_.x[2].data()};
    const std::size_t bad = first_non_finite(x, sc_.dim, p_.nlocal);
    std::unique_ptr<Error> e;
    if (bad < p_.nlocal)
      e = std::make_unique<UnstableError>(fmt::format(
          "step {} (t = {:.6g}): particle {} has a non-finite position ({}, {}, {}): the integration blew up; reduce "
          "run.dt (now {:g})",
          step, static_cast<double>(step) * sc_.dt, p_.id[bad], p_.x[0][bad], p_.x[1][bad],
          sc_.dim == 3 ? p_.x[2][bad] : 0.0, sc_.dt));
    comm::agree(comm_, e.get());
  }
  // The longest step of any particle now, or an upper bound of it: the step's decision where there is one
  // (step2 >= 0: the drift's steps of the awake particles and the sleepers' longest step at the last rebuild, with no
  // pass over v and no reduction of its own), else a pass and a max over the ranks. The adaptive skin follows it,
  // and M grows by at least this much a step until the next rebuild (least_step_), so that a sleeper's own motion
  // is a known share of M (the wake keys below).
  if (step2 < 0.0) {
    const double* v[3] = {p_.v[0].data(), p_.v[1].data(), p_.v[2].data()};
    step2 = comm::all_reduced(comm_, max_step2(v, sc_.dim, p_.nlocal, sc_.dt), comm::Reduce::Max);
  }
  least_step_ = std::sqrt(step2);
  skin_ = choose_skin(least_step_);
  // The free-flight claims and contact marks are made again once the lists are (the claims in the bounds pass, the
  // marks at the end): not held through the sort and the list build (peak memory).
  std::vector<std::uint16_t>().swap(fly_until_);
  std::vector<std::uint8_t>().swap(touched_);
  {
    Scoped s(tm_, kComm);
    rebalance_slabs();
    // The old lists are dead from here on (migration and the sort renumber the particles): freed before the sort,
    // so that they and its scratch are never held together (peak memory).
    nl_.entries_hint = nl_.index.size();
    std::vector<std::uint32_t>().swap(nl_.offset);
    std::vector<std::uint32_t>().swap(nl_.index);
    std::vector<float>().swap(nl_.gap);
    slab_.migrate(p_, moved_bound_);  // moved_bound_: every particle's displacement since the last build
  }
  {
    Scoped s(tm_, kNeighbor);
    sort_owned_by_cell(p_, slab_.grid(), sort_order_, sort_scratch_, accel_live, &nl_.cell_start);
    // and the sort's scratch (if a was live) goes before the lists are built: the partition allocates it again once
    // it has let the old copy of the lists go (with glibc keeping freed memory, from the heap: no page faults)
    std::vector<double>().swap(sort_scratch_);
  }
  {
    Scoped s(tm_, kComm);
    slab_.build_ghosts(p_, with_v_);
  }
  std::vector<std::uint32_t> lo, ls(kWakeBuckets + 2), ro, rs(kWakeBuckets + 2);  // the refresh order (below)
  {
    Scoped s(tm_, kNeighbor);
    index_cells(p_, slab_.grid(), slab_.n_left_ghosts(), nl_, true);
    build_neighbor_lists(p_, slab_.grid(), 2.0 * sc_.R + skin_, nl_, &sort_order_);  // (the order is spent)
    if (size_ == 1) {
      // One rank is its own neighbour: every ghost is a copy of one of its own particles, with the same id and
      // coordinates (unshifted: min_image wraps every pair). The lists name the particle itself instead, so no
      // ghost copy has to be refreshed between rebuilds (the step graph has no halo on one rank), the lines
      // a step reads are the particles' own (a ghost copy would be written by one thread and read by another every
      // step), and the free-flight gate can judge those pairs as owned
      // ones. Same ids, so each list stays sorted by id; the same values, so the same bits.
      const std::size_t n = p_.nlocal;
      std::uint32_t* idx = nl_.index.data();
      const std::size_t m = nl_.index.size();
      task_ranges(m, [&](std::size_t q0, std::size_t q1) {
        for (std::size_t q = q0; q < q1; ++q)
          if (idx[q] >= n) idx[q] = static_cast<std::uint32_t>(slab_.ghost_source(idx[q], n));
      });
    }
    std::vector<std::uint32_t>().swap(nl_.cell_start);  // the partition below reorders the particles: not needed
    moved_bound_ = 0;
    // Wake buckets from each particle's nearest list entry (raised where the owned neighbours' own steps allow:
    // pair_wake_keys), then the blocks and the wake partition, then the gap bounds of the entries (a margin of 1e-9 R
    // covers the rounding of r and M; the float is rounded down): the bounds are made in the final order, so the
    // partition moves no per-entry array (time, and peak memory).
    // With neighbor.free_flight, also each entry's free-flight steps (kernels/force.hpp free_flight_steps): for j
    // owned, from the positions now and s = v dt (a particle with no contact keeps its v bit for bit: a = 0); 0 for a
    // ghost j (its copy is refreshed from elsewhere: no claim).
    const std::size_t n = p_.nlocal;
    wake_h_ = 0.5 * skin_ / kWakeBuckets;
    // per particle during this rebuild: (segment, bucket) of the interior ones, bucket of the boundary ones
    std::vector<std::uint16_t> wake_key(n);
    EntryBounds eb;
    eb.two_r = 2.0 * sc_.R;
    eb.margin = bound_margin();
    eb.dt = sc_.dt;
    eb.flight = sc_.free_flight;
    const double rho = free_flight_radius(eb.two_r, sc_.L, sc_.dim);
    eb.rho2 = rho * rho;
    eb.wake_h = wake_h_;
    eb.step = least_step_;
    eb.buckets = kWakeBuckets;
    eb.bounds = false;
    entry_bounds(p_, sc_.L, nl_, eb, wake_key.data());
    pair_wake_keys(p_, sc_.L, nl_, eb, wake_key.data(), &sort_order_);  // (the order is idle until cut_blocks)
    if (opt_.hooks.wake_all) std::fill(wake_key.begin(), wake_key.end(), std::uint16_t{0});  // (test hook)
    // One rank sends nothing (its lists name no ghost): all its particles are interior, in dense segments.
    in_b_ = size_ == 1 ? 0 : std::min(slab_.send_left_end(), n);
    in_e_ = size_ == 1 ? n : std::max(in_b_, slab_.send_right_begin());
    cut_blocks(wake_key, accel_live);
    eb.bounds = true;
    if (sc_.free_flight) fly_until_.resize(n);  // each particle's least free-flight steps, from the same pass
    entry_bounds(p_, sc_.L, nl_, eb, nullptr, sc_.free_flight ? fly_until_.data() : nullptr);
    if (size_ > 1) {  // (one rank refreshes no ghost: its lists name none, above)
      // each send range's particles by bucket, as positions in the range, for the ghost refresh of the awake
      // buckets only (stable counting sorts)
      auto by_bucket = [&](std::size_t b, std::size_t e, std::vector<std::uint32_t>& ord, std::vector<std::uint32_t>& starts) {
        std::fill(starts.begin(), starts.end(), 0u);
        for (std::size_t i = b; i < e; ++i) ++starts[wake_key[i] + 1u];
        for (int k = 0; k <= kWakeBuckets; ++k) starts[k + 1] += starts[k];
        ord.resize(starts[kWakeBuckets + 1]);
        std::vector<std::uint32_t> fill(starts.begin(), starts.end() - 1);
        for (std::size_t i = b; i < e; ++i) ord[fill[wake_key[i]]++] = static_cast<std::uint32_t>(i - b);
      };
      const std::size_t srb = std::min(slab_.send_right_begin(), n);
      by_bucket(0, std::min(slab_.send_left_end(), n), lo, ls);
      by_bucket(srb, n, ro, rs);
    }
    std::vector<std::uint16_t>().swap(wake_key);  // its last use: not held through the rest of the rebuild
    find_block_deps();
    wake_ = 1;
    // The sleeping particles have a = 0 (nothing within 2R + h, so no contact now) and add 0.0 to their velocity (as
    // the kick would: no -0.0 survives); each one's step length stays the same until it wakes.
    idle_step2_ = 0;
    idle_finite_ = true;
    sleep_v2_.assign(kWakeBuckets + 1, comm::ExactAccumulator{});
    // the largest step, the finite flag and the bucket sums per block, then merged (max, and, exact sums)
    {
      const int nb = blocks();
      const std::size_t K1 = kWakeBuckets + 1;
      std::vector<double> top(static_cast<std::size_t>(nb), 0.0);
      std::vector<char> finite(static_cast<std::size_t>(nb), 1);
      std::vector<comm::ExactAccumulator> v2sum(static_cast<std::size_t>(nb) * K1);
      for_blocks([&](int b) {
        const std::size_t ub = static_cast<std::size_t>(b);
        double t = 0;  // the task's own until its end (the blocks' slots share cache lines)
        bool fin = true;
        for (int k = 1; k <= kWakeBuckets; ++k) {
          comm::ExactAccumulator acc;
          in_block(b, k, k + 1, [&](auto at, std::size_t i0, std::size_t i1) {
            for (std::size_t q = i0; q < i1; ++q) {
              const std::size_t i = at(q);
              double s2 = 0, v2 = 0;
              for (int d = 0; d < sc_.dim; ++d) {
                p_.a[d][i] = 0.0;
                if (p_.v[d][i] == 0.0) p_.v[d][i] = 0.0;  // (as v += 0.0: -0.0 becomes +0.0; no store else)
                const double st = p_.v[d][i] * sc_.dt;
                s2 += st * st;
                v2 += p_.v[d][i] * p_.v[d][i];  // as kinetic_energy sums it
              }
              acc.add(v2);
              if (!(s2 <= 1e300)) fin = false;
              t = s2 > t ? s2 : t;
            }
          });
          v2sum[ub * K1 + static_cast<std::size_t>(k)] = acc;
        }
        top[ub] = t;
        finite[ub] = fin ? 1 : 0;
      });
      for (int b = 0; b < nb; ++b) {
        const std::size_t ub = static_cast<std::size_t>(b);
        idle_step2_ = top[ub] > idle_step2_ ? top[ub] : idle_step2_;
        idle_finite_ = idle_finite_ && finite[ub] != 0;
        for (int k = 1; k <= kWakeBuckets; ++k) sleep_v2_[k].merge(v2sum[ub * K1 + static_cast<std::size_t>(k)]);
      }
    }
    idle_step_ = step;
    built_step_ = step;
    if (sc_.free_flight) {
      const std::uint32_t* off = nl_.offset.data();
      touched_.assign(p_.total(), 0);
      std::fill(touched_.begin() + static_cast<std::ptrdiff_t>(n), touched_.end(), std::uint8_t{1});
      if (accel_live)  // a restart's a is live: the particles with a != 0 have had their contact already
        for (std::size_t i = 0; i < n; ++i) {
          bool hit = false;
          for (int k = 0; k < sc_.dim; ++k) hit = hit || p_.a[k][i] != 0.0;
          if (hit) mark_touched(touched_.data(), off, nl_.index.data(), n, i);
        }
    }
    ++rebuilds_;
  }
  if (size_ == 1) return;
  Scoped c(tm_, kComm);
  slab_.set_refresh_order(std::move(lo), std::move(ls), std::move(ro), std::move(rs));
}

}  // namespace granular::detail
