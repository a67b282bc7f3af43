// The activity pass of a rebuild (no MPI): the gap bound and free-flight steps of every list entry and the wake
// key of every owned particle (entry_bounds), and the partition of the owned particles by key (partition_by_key).
#pragma once
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "kernels/neighbor_lists.hpp"
#include "kernels/particles.hpp"

namespace granular {

// The gap bound of a pair at squared distance r2: (sqrt(r2) - 2R) / 2 less a margin (which covers the rounding of r2
// and of the displacement bound M it is compared with), rounded down to float.
// half_gap is the double value (the wake keys use it), gap_bound_of its float rounded down.
inline double half_gap(double r2, double two_r, double margin) { return 0.5 * (std::sqrt(r2) - two_r) - margin; }
inline float gap_bound_of(double r2, double two_r, double margin) {
  const double gq = half_gap(r2, two_r, margin);
  float gf = static_cast<float>(gq);
  if (static_cast<double>(gf) > gq) gf = std::nextafter(gf, -INFINITY);
  return gf;
}

// Per list entry (i, j) of the owned particles: nl.gap[q] = gap_bound_of(r2), the pair's half gap (r - 2R) / 2
// less margin, rounded down to float; with flight, nl.flight[q] = free_flight_steps (kernels/force.hpp) for j owned, from the
// positions now and s = v dt, and 0 for a ghost j (its copy is refreshed from elsewhere: no claim). wake_key[i] =
// the bucket of i's nearest entry: g < wake_h ? 0 : min(buckets - 1, floor(g / wake_h)) with g its least half gap
// (double), buckets for an empty list. The AVX-512 path gives the same bits as the scalar one (same operations in
// the same order, no FMA contraction).
// The two outputs can be had apart: bounds = false writes no gap or flight, wake_key = nullptr no keys (the engine
// takes the keys before the wake partition and the bounds after it, so that the partition moves no per-entry array).
struct EntryBounds {
  double two_r = 2.0, margin = 0.0, dt = 0.0, rho2 = 0.0, wake_h = 1.0;
  bool flight = false, bounds = true;
  int buckets = 1;
};
void entry_bounds(const Particles& p, double L, NeighborLists& nl, const EntryBounds& eb, std::uint16_t* wake_key);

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
