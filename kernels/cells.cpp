#include "kernels/cells.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "kernels/contact.hpp"

namespace granular {

CellGrid make_grid(int dim, double L, double cutoff) {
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
  g.cx0 = 0;
  g.nl = g.nc[0];
  return g;
}

int CellGrid::global_layer(double x) const {
  int c = static_cast<int>(x / w[0]);
  return c < 0 ? 0 : (c >= nc[0] ? nc[0] - 1 : c);
}

int CellGrid::cell_yz(double y, double z) const {
  int cy = static_cast<int>(y / w[1]);
  cy = cy < 0 ? 0 : (cy >= nc[1] ? nc[1] - 1 : cy);
  int cz = 0;
  if (dim == 3) {
    cz = static_cast<int>(z / w[2]);
    cz = cz < 0 ? 0 : (cz >= nc[2] ? nc[2] - 1 : cz);
  }
  return cy * nc[2] + cz;
}

namespace {
inline int owned_cell(const Particles& p, const CellGrid& g, std::size_t i) {
  const int lx = g.global_layer(p.x[0][i]) - g.cx0 + 1;
  return lx * g.cells_per_layer() + g.cell_yz(p.x[1][i], g.dim == 3 ? p.x[2][i] : 0.0);
}
}  // namespace

void sort_owned_by_cell(Particles& p, const CellGrid& g, std::vector<std::size_t>& order,
                        std::vector<double>& scratch) {
  const std::size_t n = p.nlocal;
  order.resize(n);
  std::iota(order.begin(), order.end(), std::size_t{0});
  std::vector<int> cell(n);
  for (std::size_t i = 0; i < n; ++i) cell[i] = owned_cell(p, g, i);
  std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return cell[a] != cell[b] ? cell[a] < cell[b] : p.id[a] < p.id[b];
  });
  scratch.resize(n);
  auto permute = [&](double* arr) {
    for (std::size_t i = 0; i < n; ++i) scratch[i] = arr[order[i]];
    std::copy(scratch.begin(), scratch.begin() + static_cast<std::ptrdiff_t>(n), arr);
  };
  for (int k = 0; k < p.dim; ++k) {
    permute(p.x[k].data());
    permute(p.v[k].data());
    permute(p.a[k].data());
  }
  std::vector<std::uint64_t> ids(n);
  for (std::size_t i = 0; i < n; ++i) ids[i] = p.id[order[i]];
  std::copy(ids.begin(), ids.end(), p.id.begin());
}

void index_cells(const Particles& p, const CellGrid& g, std::size_t n_left, NeighborLists& nl) {
  const int nc = g.ncells(), cpl = g.cells_per_layer();
  std::vector<std::size_t> count(nc + 1, 0);
  for (std::size_t i = 0; i < p.nlocal; ++i) ++count[owned_cell(p, g, i) + 1];
  const std::size_t ng = p.nghost;
  for (std::size_t j = 0; j < ng; ++j) {
    const std::size_t i = p.nlocal + j;
    const int lx = j < n_left ? 0 : g.nl + 1;
    ++count[lx * cpl + g.cell_yz(p.x[1][i], g.dim == 3 ? p.x[2][i] : 0.0) + 1];
  }
  // Storage order is: owned (layers 1..nl), then left ghosts (layer 0), then right ghosts (layer nl+1). Cell
  // starts are therefore assigned in that order, not in layer order.
  nl.cell_start.assign(nc + 1, 0);
  std::size_t pos = 0;
  auto assign_layer = [&](int lx) {
    for (int c = lx * cpl; c < (lx + 1) * cpl; ++c) {
      nl.cell_start[c] = pos;
      pos += count[c + 1];
    }
  };
  for (int lx = 1; lx <= g.nl; ++lx) assign_layer(lx);
  assign_layer(0);
  assign_layer(g.nl + 1);
  nl.cell_start[nc] = pos;
  nl.cell_count.assign(count.begin() + 1, count.end());
}

void build_neighbor_lists(const Particles& p, const CellGrid& g, double rlist, NeighborLists& nl) {
  const int cpl = g.cells_per_layer();
  const std::size_t n = p.nlocal;
  const double rl2 = rlist * rlist;
  const int D = g.dim;
  const double L = g.L, hL = g.half_L;
  nl.offset.assign(n + 1, 0);
  std::vector<std::uint32_t> counts(n, 0);
  // Two passes (count, fill) so the lists land in one array without per-thread buffers.
  auto visit = [&](std::size_t i, auto&& emit) {
    const int lx = g.global_layer(p.x[0][i]) - g.cx0 + 1;
    int cy = static_cast<int>(p.x[1][i] / g.w[1]);
    cy = cy < 0 ? 0 : (cy >= g.nc[1] ? g.nc[1] - 1 : cy);
    int cz = 0;
    if (D == 3) {
      cz = static_cast<int>(p.x[2][i] / g.w[2]);
      cz = cz < 0 ? 0 : (cz >= g.nc[2] ? g.nc[2] - 1 : cz);
    }
    const int zr = D == 3 ? 1 : 0;
    for (int dx = -1; dx <= 1; ++dx) {
      const int ax = lx + dx;
      for (int dy = -1; dy <= 1; ++dy) {
        const int ay = (cy + dy + g.nc[1]) % g.nc[1];
        for (int dz = -zr; dz <= zr; ++dz) {
          const int az = (cz + dz + g.nc[2]) % g.nc[2];
          const int c = ax * cpl + ay * g.nc[2] + az;
          const std::size_t b = nl.cell_start[c], e = b + nl.cell_count[c];
          for (std::size_t j = b; j < e; ++j) {
            if (j == i) continue;
            double r2 = 0;
            for (int k = 0; k < D; ++k) {
              const double d = min_image(p.x[k][i] - p.x[k][j], L, hL);
              r2 += d * d;
            }
            if (r2 < rl2) emit(j);
          }
        }
      }
    }
  };
#pragma omp parallel for schedule(dynamic, 256)
  for (std::size_t i = 0; i < n; ++i) {
    std::uint32_t c = 0;
    visit(i, [&](std::size_t) { ++c; });
    counts[i] = c;
  }
  for (std::size_t i = 0; i < n; ++i) nl.offset[i + 1] = nl.offset[i] + counts[i];
  nl.index.resize(nl.offset[n]);
#pragma omp parallel for schedule(dynamic, 256)
  for (std::size_t i = 0; i < n; ++i) {
    std::uint32_t* out = nl.index.data() + nl.offset[i];
    std::uint32_t m = 0;
    visit(i, [&](std::size_t j) { out[m++] = static_cast<std::uint32_t>(j); });
    std::sort(out, out + m, [&](std::uint32_t a, std::uint32_t b) { return p.id[a] < p.id[b]; });
  }
}

}  // namespace granular
