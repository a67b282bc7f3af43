// The cell grid: make_grid, which chooses the cells (CellGrid's lookups are inline in kernels/cell_grid.hpp).
#include "kernels/cell_grid.hpp"

#include <algorithm>
#include <cmath>

namespace granular {

CellGrid make_grid(int dim, double L, double cutoff, std::int64_t particles) {
  CellGrid g;
  g.dim = dim;
  g.L = L;
  g.half_L = 0.5 * L;
  for (int k = 0; k < 3; ++k) {
    if (k < dim) {
      g.nc[k] = std::max(1, static_cast<int>(std::floor(L / cutoff)));
      g.w[k] = L / g.nc[k];
    } else {
      g.nc[k] = 1;
      g.w[k] = L;
    }
  }
  if (particles > 0) {
    const double per_layer = 1.0 * static_cast<double>(particles) / g.nc[0];
    const int cap = std::max(3, static_cast<int>(std::floor(std::pow(per_layer, 1.0 / (dim - 1)))));
    for (int k = 1; k < dim; ++k)
      if (g.nc[k] > cap) {
        g.nc[k] = cap;
        g.w[k] = L / cap;
      }
  }
  g.cx0 = 0;
  g.nl = g.nc[0];
  return g;
}

}  // namespace granular
