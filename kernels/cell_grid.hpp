// The cell grid of one rank (no MPI): CellGrid, its cell lookups, make_grid.
//
// The global box is cut into nc[0] x nc[1] (x nc[2]) cells of side >= list cutoff (2R + skin). A rank owns the
// x-layers [cx0, cx0 + nl) and holds two ghost layers: local layer 0 (copies of the left neighbour's last layer)
// and nl + 1 (the right neighbour's first). Owned particles sit in local layers 1..nl. y and z are periodic inside
// the rank, x periodicity comes from the ghost layers; coordinates are never shifted, distances use the minimum
// image. With at least 3 cells per side a pair is found once, and a particle never meets its own image.
#pragma once
#include <cstdint>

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

// Defined here, inline: index_cells (kernels/cell_sort.cpp) calls them for every ghost, and the cell sort does the
// same arithmetic (OwnedCells there) for every owned particle.
inline int CellGrid::global_layer(double x) const {
  int c = static_cast<int>(x / w[0]);
  return c < 0 ? 0 : (c >= nc[0] ? nc[0] - 1 : c);
}

inline int CellGrid::cell_yz(double y, double z) const {
  int cy = static_cast<int>(y / w[1]);
  cy = cy < 0 ? 0 : (cy >= nc[1] ? nc[1] - 1 : cy);
  int cz = 0;
  if (dim == 3) {
    cz = static_cast<int>(z / w[2]);
    cz = cz < 0 ? 0 : (cz >= nc[2] ? nc[2] - 1 : cz);
  }
  return cy * nc[2] + cz;
}

// Chooses the cells: nc = floor(L / cutoff) per side (at least 3 required; checked by the caller). Given the
// particle count, the cells across the slabs (y, z) are made larger where a very dilute box would otherwise hold
// far more cells than particles (alpha = 1e-5: 7.8e8 cells for 32768 particles): at most about 1 cell per
// particle overall, never fewer than 3 per side. Larger cells add candidates to the stencil scan but fewer,
// fuller stencil ranges and smaller cell arrays; about one cell per particle built the paper's gas's lists
// fastest (bench/RESULTS.md).
CellGrid make_grid(int dim, double L, double cutoff, std::int64_t particles = 0);

}  // namespace granular
