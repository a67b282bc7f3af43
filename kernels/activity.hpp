// The activity pass of a rebuild (no MPI): the gap bound and free-flight steps of every list entry and the wake
// key of every owned particle (entry_bounds, pair_wake_keys), and the partition of the owned particles by key
// (partition_by_key).
#pragma once
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "kernels/integrate.hpp"
#include "kernels/neighbor_lists.hpp"
#include "kernels/particles.hpp"

namespace granular {

// The gap bound of a pair at squared distance r2: (sqrt(r2) - 2R) / 2 less a margin (which covers the rounding of r2
// and of the displacement bound M it is compared with), rounded down to float.
// half_gap is the double value, gap_bound_of its float rounded down.
inline double half_gap(double r2, double two_r, double margin) { return 0.5 * (std::sqrt(r2) - two_r) - margin; }
inline float gap_bound_of(double r2, double two_r, double margin) {
  const double gq = half_gap(r2, two_r, margin);
  float gf = static_cast<float>(gq);
  if (static_cast<double>(gf) > gq) gf = std::nextafter(gf, -INFINITY);
  return gf;
}

// The wake gap of a particle whose nearest entry is at squared distance r2 and whose own step is own times the
// least growth u of the displacement bound M per step: (r - 2R) / (1 + own) less margin. Asleep, the particle
// moves by exactly its own step each step, at most own M in all, and its neighbours at most M each, so nothing
// touches it while (1 + own) M < r - 2R. own = 1 gives the half gap, bit for bit (a halving is exact).
inline double wake_gap(double r2, double own, double two_r, double margin) {
  return (std::sqrt(r2) - two_r) / (1.0 + own) - margin;
}
// own = min(1, |v dt| / u) for a particle of velocity v (u <= 0: 1, the bound M for the particle itself).
inline double own_share(const double* const* v, std::size_t i, int dim, double dt, double u) {
  if (!(u > 0.0)) return 1.0;
  const double r = std::sqrt(step2_of(v, i, dim, dt)) / u;  // (the step as the decision's largest step takes it)
  return r < 1.0 ? r : 1.0;
}

// Per list entry (i, j) of the owned particles: nl.gap[q] = gap_bound_of(r2), the pair's half gap (r - 2R) / 2
// less margin, rounded down to float; with flight, nl.flight[q] = free_flight_steps (kernels/force.hpp) for j owned, from the
// positions now and s = v dt, and 0 for a ghost j (its copy is refreshed from elsewhere: no claim). wake_key[i] =
// the bucket of i's nearest entry: g < wake_h ? 0 : min(buckets, floor(g / wake_h)) with g = wake_gap(least r2,
// own_share(i, step)) (double), buckets for an empty list (the engine's buckets wake_h is the lists' half skin:
// key buckets, nothing to wake for before they expire). The AVX-512 path gives the same bits as the scalar
// one (same operations in the same order, no FMA contraction).
// The two outputs can be had apart: bounds = false writes no gap or flight, wake_key = nullptr no keys (the engine
// takes the keys before the wake partition and the bounds after it, so that the partition moves no per-entry array).
// step: the least growth of M per step in the coming interval (0: unknown, every own share 1).
struct EntryBounds {
  double two_r = 2.0, margin = 0.0, dt = 0.0, rho2 = 0.0, wake_h = 1.0, step = 0.0;
  bool flight = false, bounds = true;
  int buckets = 1;
};
// least_flight (with bounds and flight; may be nullptr): each owned particle's least nl.flight over its entries,
// 65535 for an empty list.
void entry_bounds(const Particles& p, double L, NeighborLists& nl, const EntryBounds& eb, std::uint16_t* wake_key,
                  std::uint16_t* least_flight = nullptr);

// The wake keys refined with both ends' own shares (after entry_bounds' keys, which bound every neighbour's
// displacement by M). A sleeper moves by exactly its own step each step, at most own M in all, and once its bucket k
// wakes (M >= W = k wake_h) by at most the growth of M a step: its displacement is at most max(own M, M - (1 - own)
// W). So an owned pair (i, j), i asleep, cannot touch while own_i M + max(own_j M, M - (1 - own_j) W_j) < D (D the
// gap r - 2R less twice the margin): before the least M solving either, min(D / (own_i + own_j), (D + (1 - own_j)
// W_j) / (1 + own_i)). A ghost j counts as awake from the start (own_j = 1, W_j = 0: entry_bounds' bound). Each
// particle's key is the bucket of the least of those over its entries, never below the key it had on entry (which
// holds whatever its neighbours do), found for all particles together: every key starts at buckets and falls, pass
// by pass, until the keys are a fixpoint (each valid given the buckets its neighbours wake in; after 24 passes without
// one, the keys on entry stay). The keys do not depend on the particles' order, but on which neighbours are ghosts.
// Keys only rise from entry_bounds', so a particle sleeps at least as long, and nothing it could touch is missed:
// the same bits.
// eb.step = 0 (no least growth of M known): every own share is 1 and the keys stay as they are.
// scratch, if given, lends its storage (grown as needed, contents lost): a caller with an idle index array saves
// that much peak memory.
void pair_wake_keys(const Particles& p, double L, const NeighborLists& nl, const EntryBounds& eb,
                    std::uint16_t* wake_key, std::vector<std::uint32_t>* scratch = nullptr);

// Stable counting sort of the owned particles [b, e) by key[i] < nkeys (key indexed by the particle's index before
// the sort), permuting id, x, v, a and renumbering the lists (gap and flight are cleared: entry_bounds makes them
// for the new order); starts[k]
// (k = 0..nkeys) receives where group k begins (starts[nkeys] = e). The engine sorts the particles that are
// nobody's ghosts by (block, when they can first touch something), so the send ranges keep their order and the
// particles that need per-step work are one dense run per block.
// Storage order changes no result: the lists stay sorted by id. cell_start goes stale.
// scratch_order: 2 (e - b) indices (the engine passes the cell sort's, free by then). accel_live as for the sort
// (sort_owned_by_cell, kernels/cell_sort.hpp).
void partition_by_key(Particles& p, NeighborLists& nl, std::size_t b, std::size_t e, const std::uint16_t* key,
                      int nkeys, std::size_t* starts, std::vector<std::uint32_t>& scratch_order,
                      std::vector<double>& scratch, bool accel_live = true);

}  // namespace granular
