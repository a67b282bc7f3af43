// The cell sort: the owned particles in cell order (sort_owned_by_cell), the start of every local cell
// (index_cells), and the permutation of the owned particles that this sort and the wake partition share.
#include "kernels/cell_sort.hpp"
#include "kernels/cells_detail.hpp"
#include "kernels/task_loop.hpp"

#include <algorithm>
#include <cstring>
#include <utility>
#include <omp.h>

namespace granular {

namespace {
// The cell of an owned particle, in storage order (owned layer 1 is slot 0): CellGrid::global_layer and cell_yz on
// copies of the grid's numbers (stores of the cells could alias the grid's ints, and would make a loop reload them,
// one particle at a time, instead of running in SIMD lanes).
struct OwnedCells {
  double w0, w1, w2;
  int n0, n1, n2, cx0, cpl;
  explicit OwnedCells(const CellGrid& g)
      : w0(g.w[0]), w1(g.w[1]), w2(g.w[2]), n0(g.nc[0]), n1(g.nc[1]), n2(g.nc[2]), cx0(g.cx0),
        cpl(g.cells_per_layer()) {}
  template <bool D3>
  int of(double x, double y, double z) const {
    int c0 = static_cast<int>(x / w0), c1 = static_cast<int>(y / w1), c2 = 0;
    c0 = c0 < 0 ? 0 : (c0 >= n0 ? n0 - 1 : c0);
    c1 = c1 < 0 ? 0 : (c1 >= n1 ? n1 - 1 : c1);
    if constexpr (D3) {
      c2 = static_cast<int>(z / w2);
      c2 = c2 < 0 ? 0 : (c2 >= n2 ? n2 - 1 : c2);
    }
    return (c0 - cx0) * cpl + c1 * n2 + c2;
  }
};
inline int owned_cell(const Particles& p, const CellGrid& g, std::size_t i) {
  const OwnedCells oc(g);
  return g.dim == 3 ? oc.of<true>(p.x[0][i], p.x[1][i], p.x[2][i]) : oc.of<false>(p.x[0][i], p.x[1][i], 0.0);
}
}  // namespace

namespace detail {
namespace {
// dst[q] = src[order[q]] for q in [0, m), 8-byte words, in parts (dst and src distinct). The pointers are the
// part's own locals: through the enclosing lambdas' references they would be reloaded at every store.
template <class T, class U>
void gather_parts(T* dst, const U* src, const std::uint32_t* order, std::size_t m) {
  static_assert(sizeof(T) == sizeof(U));
  task_ranges(m, [dst, src, order](std::size_t q0, std::size_t q1) {
    T* __restrict d = dst;
    const U* __restrict s = src;
    const std::uint32_t* __restrict o = order;
    for (std::size_t q = q0; q < q1; ++q) std::memcpy(&d[q], &s[o[q]], sizeof(T));
  });
}
// dst[q] = src[q] for q in [0, m), in parts
template <class T, class U>
void copy_parts(T* dst, const U* src, std::size_t m) {
  static_assert(sizeof(T) == sizeof(U));
  task_ranges(m, [dst, src](std::size_t q0, std::size_t q1) { std::memcpy(dst + q0, src + q0, (q1 - q0) * sizeof(T)); });
}
}  // namespace

// (kernels/cells_detail.hpp says what it does)
void permute_owned(Particles& p, const std::uint32_t* order, std::size_t b, std::size_t m,
                   std::vector<double>& scratch, bool accel_live) {
  const std::size_t total = p.total();
  // each array: gather into a spare, then (the spare is not the array's own) copy back or swap; each a task loop
  // (a copy back may overwrite what another part gathers from)
  double* sc;
  if (accel_live) {
    scratch.resize(std::max(scratch.size(), m));
    sc = scratch.data();
    for (int k = 0; k < p.dim; ++k)
      for (double* arr : {p.x[k].data(), p.v[k].data(), p.a[k].data()}) {
        gather_parts(sc, arr, order, m);
        copy_parts(arr + b, sc, m);
      }
  } else {
    std::vector<double>& spare = p.a[0];
    for (int k = 0; k < p.dim; ++k)
      for (std::vector<double>* arr : {&p.x[k], &p.v[k]}) {
        const double* src = arr->data();
        double* dst = spare.data();
        std::copy(src, src + b, dst);
        std::copy(src + b + m, src + total, dst + b + m);
        gather_parts(dst + b, src, order, m);
        arr->swap(spare);
      }
    sc = p.a[0].data();
  }
  std::uint64_t* ids = p.id.data();
  gather_parts(sc, ids, order, m);
  copy_parts(ids + b, sc, m);
}
}  // namespace detail

void sort_owned_by_cell(Particles& p, const CellGrid& g, std::vector<std::uint32_t>& order,
                        std::vector<double>& scratch, bool accel_live, std::vector<std::uint32_t>* cell_start) {
  // Counting sort by cell, stable (each cell's particles keep their index order). No order by id inside a cell:
  // nothing depends on it (the lists are sorted by id, every sum over particles is exact or per particle, and the
  // state hash is a sum over ids); it cost a quarter of the sort.
  const std::size_t n = p.nlocal;
  const int nc = g.nl * g.cells_per_layer();  // the owned cells
  // 32-bit cell offsets: a box can hold a cell per particle, and these arrays are per cell. end[c] = where cell c
  // ends; the scatter (backwards, so each cell keeps index order) moves it down to where c begins. The particles'
  // cells (the divisions, on the threads) go into the second half of order, which the wake partition sizes to 2 n
  // anyway: no extra memory at the peak.
  std::vector<std::uint32_t> own_end;
  if (cell_start) cell_start->assign(static_cast<std::size_t>(g.ncells()) + 1, 0);
  else own_end.assign(static_cast<std::size_t>(nc), 0);
  std::uint32_t* end = cell_start ? cell_start->data() : own_end.data();
  order.resize(std::max(order.size(), 2 * n));
  std::uint32_t* cell = order.data() + n;
  // The counting sort in parts without a count array per part: part t owns the cells [c0, c1) (an equal share),
  // reads every particle's cell and counts, then places, only those in its share. Each part reads the n cells twice,
  // so there are as many parts as threads (not more), but the random increments and writes, the slow part, are
  // shared out; and the order is the same as one pass's (each cell's particles by index).
  task_ranges(n, [&](std::size_t i0, std::size_t i1) {
    const OwnedCells oc(g);
    const double* X0 = p.x[0].data();
    const double* X1 = p.x[1].data();
    std::uint32_t* __restrict out = cell;
    if (g.dim == 3) {
      const double* X2 = p.x[2].data();
      for (std::size_t i = i0; i < i1; ++i) out[i] = static_cast<std::uint32_t>(oc.of<true>(X0[i], X1[i], X2[i]));
    } else {
      for (std::size_t i = i0; i < i1; ++i) out[i] = static_cast<std::uint32_t>(oc.of<false>(X0[i], X1[i], 0.0));
    }
  });
  const int T = std::min(loop_parts(n), loop_threads());
  if (T == 1) {
    for (std::size_t i = 0; i < n; ++i) ++end[cell[i]];
    for (int c = 1; c < nc; ++c) end[c] += end[c - 1];
    for (std::size_t i = n; i-- > 0;) order[--end[cell[i]]] = static_cast<std::uint32_t>(i);
  } else {
    std::vector<std::size_t> share_total(static_cast<std::size_t>(T) + 1, 0);
    auto share = [&](int t) {
      return std::pair{static_cast<std::uint32_t>(part_cut(static_cast<std::size_t>(nc), t, T)),
                       static_cast<std::uint32_t>(part_cut(static_cast<std::size_t>(nc), t + 1, T))};
    };
    task_loop(T, [&](int t) {
      const auto [c0, c1] = share(t);
      for (std::size_t i = 0; i < n; ++i)
        if (cell[i] - c0 < c1 - c0) ++end[cell[i]];  // (unsigned: one compare for c0 <= cell < c1)
      std::size_t sum = 0;
      for (std::uint32_t c = c0; c < c1; ++c) {
        sum += end[c];
        end[c] = static_cast<std::uint32_t>(sum);
      }
      share_total[static_cast<std::size_t>(t) + 1] = sum;
    });
    for (int t = 0; t < T; ++t) share_total[static_cast<std::size_t>(t) + 1] += share_total[static_cast<std::size_t>(t)];
    task_loop(T, [&](int t) {
      const auto [c0, c1] = share(t);
      const std::uint32_t base = static_cast<std::uint32_t>(share_total[static_cast<std::size_t>(t)]);
      for (std::uint32_t c = c0; c < c1; ++c) end[c] += base;  // where cell c ends
      for (std::size_t i = n; i-- > 0;)
        if (cell[i] - c0 < c1 - c0) order[--end[cell[i]]] = static_cast<std::uint32_t>(i);
    });
  }
  // now end[c] is where cell c begins (the owned part of index_cells' cell_start, when asked for)
  if (cell_start) end[nc] = static_cast<std::uint32_t>(n);
  detail::permute_owned(p, order.data(), 0, n, scratch, accel_live);
}

void index_cells(const Particles& p, const CellGrid& g, std::size_t n_left, NeighborLists& nl, bool owned_known) {
  const int nc = g.ncells(), cpl = g.cells_per_layer(), owned = g.nl * cpl;
  // Cells are numbered in storage order (CellGrid::slot): owned layers 1..nl, then ghost layer 0, then ghost layer
  // nl + 1, so one prefix sum of the counts gives every cell's start and cell c ends where c + 1 starts.
  std::vector<std::uint32_t>& start = nl.cell_start;
  int from = 0;  // the prefix sum starts here
  if (owned_known) {  // the sort left the owned starts and start[owned] = nlocal: count the ghosts only
    std::fill(start.begin() + owned + 1, start.end(), 0u);
    from = owned;
  } else {
    start.assign(nc + 1, 0);
    for (std::size_t i = 0; i < p.nlocal; ++i) ++start[owned_cell(p, g, i) + 1];
  }
  const std::size_t ng = p.nghost;
  for (std::size_t j = 0; j < ng; ++j) {
    const std::size_t i = p.nlocal + j;
    const int slot = g.slot(j < n_left ? 0 : g.nl + 1);
    ++start[slot * cpl + g.cell_yz(p.x[1][i], g.dim == 3 ? p.x[2][i] : 0.0) + 1];
  }
  for (int c = from; c < nc; ++c) start[c + 1] += start[c];
}

}  // namespace granular
