// Box-counting dimension of a set of grid cells (docs/PHYSICS.md: N(eps) occupied boxes of side eps, D = -dlog N /
// dlog eps, fitted from the cell size up to L/4). Works on any g^d grid (x-planes, layout of kernels/density.hpp).
// Box sides are the divisors of g up to g/4 when there are at least 4 of them (48^3: 1 2 3 4 6 8 12; 50^3:
// 1 2 5 10), so every box is whole; otherwise powers of 2 (or 3) up to g/4, and boxes at the upper edge are partial
// (ceil(g / s) boxes per axis), which biases the largest sizes' counts up by at most one layer of boxes.
// No MPI: comm/fft_grid.hpp counts a distributed grid with coarsen() and a reduction of the partial coarse planes.
#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

#include "kernels/density.hpp"

namespace granular::boxcount {

// Box sides in cells: the divisors s of g with 4 s <= g if there are at least 4; else base^j for j = 0, 1, ...
// while 4 base^j <= g (base 2 if g is even, else 3 if 3 divides g, else 2).
std::vector<int> box_sizes(int g);
// Number of boxes per axis for side s.
inline int boxes_per_axis(int g, int s) { return (g + s - 1) / s; }

// Marks (sets to 1) the boxes of side s cells that hold an occupied cell: fine has nx x-planes of a g^d grid, the
// first being global plane x0; coarse receives the box planes X = x0 / s .. (x0 + nx - 1) / s, each of
// boxes_per_axis(g, s)^(d-1) boxes, and must be zeroed by the caller.
void coarsen(int dim, int g, int s, std::ptrdiff_t x0, std::ptrdiff_t nx, const std::uint8_t* fine, double* coarse);

// Occupied boxes of side s on a whole g^d grid.
std::int64_t count_boxes(int dim, int g, int s, const std::uint8_t* occupied);

// D and its standard error from counts[j] boxes of side sizes[j] cells (eps = s L / g): D = -exponent of
// fit_power_law(eps, N). The fit's t_lo, t_hi are the range of eps used.
PowerFit dimension_fit(const std::vector<int>& sizes, const std::vector<std::int64_t>& counts, int g, double L);

// Box-counting dimension of a whole grid with box_sizes(g).
PowerFit box_dimension(int dim, int g, double L, const std::uint8_t* occupied);

}  // namespace granular::boxcount
