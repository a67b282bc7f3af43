// Cell grid, cell sort and Verlet neighbour lists of one rank (no MPI).
//
// The global box is cut into nc[0] x nc[1] (x nc[2]) cells of side >= list cutoff (2R + skin). A rank owns the
// x-layers [cx0, cx0 + nl) and holds two ghost layers: local layer 0 (copies of the left neighbour's last layer)
// and nl + 1 (the right neighbour's first). Owned particles sit in local layers 1..nl. y and z are periodic inside
// the rank, x periodicity comes from the ghost layers; coordinates are never shifted, distances use the minimum
// image. With at least 3 cells per side a pair is found once, and a particle never meets its own image.
#pragma once
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "kernels/particles.hpp"

namespace granular {

struct CellGrid {
  int dim = 3;
  double L = 0, half_L = 0;
  int nc[3] = {1, 1, 1};  // global cells per side
  double w[3] = {1, 1, 1};
  int cx0 = 0, nl = 0;  // first owned global x-layer, owned layer count
  int layers() const { return nl + 2; }
  int cells_per_layer() const { return nc[1] * nc[2]; }
  // Local cells are numbered in storage order: layer lx's cells are slot(lx) * cells_per_layer() + yz, with the
  // owned layers 1..nl in slots 0..nl-1, ghost layer 0 in slot nl and ghost layer nl + 1 in slot nl + 1.
  int slot(int lx) const { return lx == 0 ? nl : (lx == nl + 1 ? nl + 1 : lx - 1); }
  int ncells() const { return layers() * cells_per_layer(); }
  int cell_yz(double y, double z) const;  // index inside a layer of the cell holding (y, z)
  int global_layer(double x) const;
};

// Chooses the cells: nc = floor(L / cutoff) per side (at least 3 required; checked by the caller). Given the
// particle count, the cells across the slabs (y, z) are made larger where a very dilute box would otherwise hold
// far more cells than particles (alpha = 1e-5: 7.8e8 cells for 32768 particles): at most about 1 cell per
// particle overall, never fewer than 3 per side. Larger cells add candidates to the stencil scan but fewer,
// fuller stencil ranges and smaller cell arrays; about one cell per particle built the paper's gas's lists
// fastest (bench/RESULTS.md).
CellGrid make_grid(int dim, double L, double cutoff, std::int64_t particles = 0);

struct NeighborLists {
  // per local cell in storage order (CellGrid::slot), plus one: cell c holds particles [cell_start[c],
  // cell_start[c + 1]) (owned layers 1..nl, then ghost layer 0, then ghost layer nl+1)
  std::vector<std::uint32_t> cell_start;
  std::vector<std::uint32_t> offset;    // per owned particle i: neighbours in index[offset[i], offset[i+1])
  std::vector<std::uint32_t> index;     // local particle indices (owned or ghost), sorted by global id
  // Optional, per entry (filled by the engine at a rebuild): a lower bound on half the entry's gap, (r - 2R) / 2 at
  // the rebuild. While the displacement bound M is below it the pair cannot touch, so the force loop skips it.
  std::vector<float> gap;
  // Optional, per entry (filled by the engine at a rebuild): the free-flight steps (kernels/force.hpp FreeFlight).
  std::vector<std::uint16_t> flight;
  std::size_t entries_hint = 0;  // entries of the previous lists (a caller that frees them early sets it)
  std::vector<std::vector<std::uint32_t>> thread_buffers;  // reused by build_neighbor_lists
  std::vector<std::uint32_t> offset_scratch, index_scratch;  // reused by partition_by_key
  std::vector<float> gap_scratch;
  std::vector<std::uint16_t> flight_scratch;
};

// Sorts the owned particles [0, nlocal) by cell (stable), permuting id, x, v, a. scratch is reused.
// accel_live = false: the accelerations are dead (about to be recomputed): a is left unpermuted and its storage
// serves as the scratch (scratch is not touched), which saves 8 bytes per particle at the rebuild's peak and the
// permutation of D arrays. a then holds garbage for the caller to overwrite.
// cell_start (optional): receives the owned cells' starts (index_cells' array, sized for every cell), so that
// index_cells need not find each owned particle's cell again.
void sort_owned_by_cell(Particles& p, const CellGrid& g, std::vector<std::uint32_t>& scratch_order,
                        std::vector<double>& scratch, bool accel_live = true,
                        std::vector<std::uint32_t>* cell_start = nullptr);

// Fills cell_start for owned (layers 1..nl, already sorted) and ghosts: ghosts [nlocal, nlocal + n_left) are
// layer 0, the rest layer nl + 1, each already in cell order (their senders sorted them the same way).
// owned_known: nl.cell_start already holds the owned cells' starts from sort_owned_by_cell (and nothing moved the
// owned particles since): only the ghosts are counted.
void index_cells(const Particles& p, const CellGrid& g, std::size_t n_left_ghosts, NeighborLists& nl,
                 bool owned_known = false);

// Builds full neighbour lists (each pair in both particles' lists) of pairs closer than rlist, each list
// sorted by global id: the canonical summation order that makes the forces independent of the decomposition.
// Pairs are found once (a half stencil) where the grid has at least 3 cells across the slab, and both particles'
// lists get them; the lists do not depend on which way they were found. Clears gap and flight (they described the
// old lists).
void build_neighbor_lists(const Particles& p, const CellGrid& g, double rlist, NeighborLists& nl);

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
struct EntryBounds {
  double two_r = 2.0, margin = 0.0, dt = 0.0, rho2 = 0.0, wake_h = 1.0;
  bool flight = false;
  int buckets = 1;
};
void entry_bounds(const Particles& p, double L, NeighborLists& nl, const EntryBounds& eb, std::uint16_t* wake_key);

// Stable counting sort of the owned particles [b, e) by key[i] < nkeys (key indexed by the particle's index before
// the sort), permuting id, x, v, a and renumbering the lists (gap and flight move with their entries); starts[k]
// (k = 0..nkeys) receives where group k begins (starts[nkeys] = e). The engine sorts the particles that are
// nobody's ghosts by (thread, when they can first touch something), so the send ranges keep their order and the
// particles that need per-step work are one dense run per thread.
// Storage order changes no result: the lists stay sorted by id. cell_start goes stale.
// scratch_order: 2 (e - b) indices (the engine passes the cell sort's, free by then). accel_live as for the sort.
void partition_by_key(Particles& p, NeighborLists& nl, std::size_t b, std::size_t e, const std::uint16_t* key,
                      int nkeys, std::size_t* starts, std::vector<std::uint32_t>& scratch_order,
                      std::vector<double>& scratch, bool accel_live = true);

}  // namespace granular
