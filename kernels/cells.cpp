#include "kernels/cells.hpp"
#include "kernels/team.hpp"

#include <algorithm>
#include <atomic>
#include <cstring>
#include <cmath>
#include <numeric>
#include <stdexcept>
#include <type_traits>
#include <omp.h>
#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "kernels/contact.hpp"
#include "kernels/force.hpp"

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
// Particle b + q takes the id, x, v (and a, when accel_live) of particle order[q], q < m (order: indices into the
// particles); the others keep theirs. With a live, each array goes through one scratch array of m doubles (the ids
// as bit copies) and back. With a dead, x and v are each gathered straight into a[0]'s storage (the untouched
// [0, b) and [b + m, total) copied along), which then trades places with the array: one pass per array instead of
// two, and no scratch; the ids still go through a[0] and back (it holds at least nlocal + nghost + 8 doubles).
// Inside a parallel region: this thread's share [lo, hi) of [0, n) (kernels/team.hpp).
inline std::pair<std::size_t, std::size_t> my_share(std::size_t n) {
  const int t = omp_get_thread_num(), nt = omp_get_num_threads();
  return {team_cut(n, t, nt), team_cut(n, t + 1, nt)};
}

template <class Ord>
void permute_owned(Particles& p, const Ord* order, std::size_t b, std::size_t m, std::vector<double>& scratch,
                   bool accel_live) {
  const std::size_t total = p.total();
  double* sc;
  if (accel_live) {
    scratch.resize(std::max(scratch.size(), m));
    sc = scratch.data();
    auto permute = [&](double* arr) {
#pragma omp parallel
      {
        const auto [lo, hi] = my_share(m);
        for (std::size_t q = lo; q < hi; ++q) sc[q] = arr[order[q]];
#pragma omp barrier
        for (std::size_t q = lo; q < hi; ++q) arr[b + q] = sc[q];
      }
    };
    for (int k = 0; k < p.dim; ++k) {
      permute(p.x[k].data());
      permute(p.v[k].data());
      permute(p.a[k].data());
    }
  } else {
    std::vector<double>& spare = p.a[0];
    for (int k = 0; k < p.dim; ++k)
      for (std::vector<double>* arr : {&p.x[k], &p.v[k]}) {
        const double* src = arr->data();
        double* dst = spare.data();
#pragma omp parallel
        {
          const auto [lo, hi] = my_share(m);
          for (std::size_t q = lo; q < hi; ++q) dst[b + q] = src[order[q]];
#pragma omp single nowait
          {
            std::copy(src, src + b, dst);
            std::copy(src + b + m, src + total, dst + b + m);
          }
        }
        arr->swap(spare);
      }
    sc = p.a[0].data();
  }
  std::uint64_t* ids = p.id.data();
#pragma omp parallel
  {
    const auto [lo, hi] = my_share(m);
    for (std::size_t q = lo; q < hi; ++q) std::memcpy(&sc[q], &ids[order[q]], sizeof(double));
#pragma omp barrier
    for (std::size_t q = lo; q < hi; ++q) std::memcpy(&ids[b + q], &sc[q], sizeof(double));
  }
}

// cell of an owned particle, in storage order (owned layer 1 is slot 0)
inline int owned_cell(const Particles& p, const CellGrid& g, std::size_t i) {
  const int slot = g.global_layer(p.x[0][i]) - g.cx0;
  return slot * g.cells_per_layer() + g.cell_yz(p.x[1][i], g.dim == 3 ? p.x[2][i] : 0.0);
}
}  // namespace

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
  // The counting sort on the threads without a count array per thread: thread t owns the cells [c0, c1) (an equal
  // share), reads every particle's cell and counts, then places, only those in its share. Each thread reads the n
  // cells twice, but the random increments and writes, the slow part, are shared out; and the order is the same as
  // one thread's (each cell's particles by index).
  std::vector<std::size_t> share_total;
#pragma omp parallel
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
#pragma omp single
    share_total.assign(static_cast<std::size_t>(nt) + 1, 0);
    {
      const auto [lo, hi] = my_share(n);
      for (std::size_t i = lo; i < hi; ++i) cell[i] = static_cast<std::uint32_t>(owned_cell(p, g, i));
    }
#pragma omp barrier
    if (nt == 1) {  // (no share tests)
      for (std::size_t i = 0; i < n; ++i) ++end[cell[i]];
      for (int c = 1; c < nc; ++c) end[c] += end[c - 1];
      for (std::size_t i = n; i-- > 0;) order[--end[cell[i]]] = static_cast<std::uint32_t>(i);
    } else {  // (every thread takes this branch: the barrier inside is met by all)
      const std::uint32_t c0 = static_cast<std::uint32_t>(team_cut(static_cast<std::size_t>(nc), t, nt)),
                          c1 = static_cast<std::uint32_t>(team_cut(static_cast<std::size_t>(nc), t + 1, nt));
      for (std::size_t i = 0; i < n; ++i)
        if (cell[i] - c0 < c1 - c0) ++end[cell[i]];  // (unsigned: one compare for c0 <= cell < c1)
      std::size_t sum = 0;
      for (std::uint32_t c = c0; c < c1; ++c) {
        sum += end[c];
        end[c] = static_cast<std::uint32_t>(sum);
      }
      share_total[static_cast<std::size_t>(t) + 1] = sum;
#pragma omp barrier
      std::size_t base = 0;
      for (int u = 0; u < t; ++u) base += share_total[static_cast<std::size_t>(u) + 1];
      for (std::uint32_t c = c0; c < c1; ++c) end[c] += static_cast<std::uint32_t>(base);  // where cell c ends
      for (std::size_t i = n; i-- > 0;)
        if (cell[i] - c0 < c1 - c0) order[--end[cell[i]]] = static_cast<std::uint32_t>(i);
    }
  }
  // now end[c] is where cell c begins (the owned part of index_cells' cell_start, when asked for)
  if (cell_start) end[nc] = static_cast<std::uint32_t>(n);
  permute_owned(p, order.data(), 0, n, scratch, accel_live);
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

void build_neighbor_lists(const Particles& p, const CellGrid& g, double rlist, NeighborLists& nl) {
  // Cell-centric: the neighbour cells are found once per owned cell, with wrap-around by a compare instead of an
  // integer modulo, then every particle of the cell scans them. Each thread appends its particles' hits to a buffer
  // of its own. Only the half stencil is scanned, each pair found once, and the lists are assembled from the hits
  // (both ends of an owned pair) and sorted by id: cheaper than the full stencil (scanned by every particle, each
  // pair found from both sides), which does each distance twice. Needs at least 3 cells
  // per side across the slab, which make_grid gives every box the slab accepts.
  const int cpl = g.cells_per_layer(), ny = g.nc[1], nz = g.nc[2];
  const std::size_t n = p.nlocal;
  const double rl2 = rlist * rlist;
  const int D = g.dim;
  const double L = g.L, hL = g.half_L;
  const int zr = D == 3 ? 1 : 0;
  const int owned_cells = g.nl * cpl;
  const std::uint32_t* cs = nl.cell_start.data();
  // the previous lists' entries per particle: the first guess of the buffers' size (below)
  const double per_particle =
      n > 0 ? static_cast<double>(std::max(nl.index.size(), nl.entries_hint)) / static_cast<double>(n) : 0.0;
  // offset[i + 1] first holds the number of particle i's forward hits (no separate count array), then the offsets
  nl.offset.assign(n + 1, 0);
  std::vector<float>().swap(nl.gap);  // the old lists' gaps mean nothing now: not held through the build
  std::vector<std::uint16_t>().swap(nl.flight);
  std::uint32_t* counts = nl.offset.data() + 1;
  // A cell whose stencil crosses no periodic boundary (in x: its global layer is not the first or last; in y, z:
  // it is not in the first or last row) has all its candidates within two cell widths, and with at least 5 cells
  // per side two widths are less than L / 2: min_image is the identity there, and is skipped (the same bits).
  const bool wide = g.nc[0] >= 5 && g.nc[1] >= 5 && (D == 2 || g.nc[2] >= 5);
  // The stencil as index ranges: inside a layer the cells (cy, cz - 1..cz + 1) are consecutive in storage, so a
  // stencil row is one range (two at the z wrap), and far fewer mispredicted branches on the empty cells of a
  // dilute gas. The half stencil (each pair found once, from the cell that comes first in (dx, dy, dz) order):
  // range 0 is the own row from the own cell on (each particle starts it after itself), then the rest of
  // (dx 0, dy 0, dz +1) at the z wrap, (dx 0, dy +1), and the three rows of dx +1; owned layer 1 also scans the
  // three rows of ghost layer 0 (ghosts scan nothing). Needs at least 3 cells across the slab in y (and z), so that
  // +1 and -1 differ.
  if (!(ny >= 3 && (zr == 0 || nz >= 3))) throw std::logic_error("build_neighbor_lists: fewer than 3 cells across the slab");
  // The stencil rows of one row of cells (lx, cy): storage index of their cell cz = 0 (the own row first), and
  // whether the row is at a periodic edge in x or y. Found once per row, so a cell costs no division.
  struct Rows {
    int base[8];
    int n = 0;
    bool edge = false;
  };
  auto rows_of = [&](int lx, int cy) {
    Rows r;
    const int gx = g.cx0 + lx - 1;
    r.edge = !wide || gx == 0 || gx == g.nc[0] - 1 || cy == 0 || cy == ny - 1;
    auto add = [&](int dx, int dy) {
      int ay = cy + dy;
      ay = ay < 0 ? ay + ny : (ay >= ny ? ay - ny : ay);
      r.base[r.n++] = g.slot(lx + dx) * cpl + ay * nz;
    };
    add(0, 0);
    add(0, 1);
    for (int dy = -1; dy <= 1; ++dy) add(1, dy);
    if (lx == 1)
      for (int dy = -1; dy <= 1; ++dy) add(-1, dy);
    return r;
  };
  // The half stencil of cell c (column cz of the rows R) as index ranges [rb, re): range 0 is the own cell and the
  // next (dz +1, wrapping to the row's first cell), then (cz - 1..cz + 1) of each other row (two ranges at the z
  // wrap).
  auto half_stencil = [&](int c, int cz, const Rows& R, std::size_t* rb, std::size_t* re, bool& wraps) {
    wraps = R.edge || (zr == 1 && (cz == 0 || cz == nz - 1));
    int m = 0;
    if (zr == 0 || cz == nz - 1) {
      rb[m] = cs[c];
      re[m] = cs[c + 1];
      ++m;
      if (zr == 1) {  // dz = +1 wraps to the row's first cell
        rb[m] = cs[R.base[0]];
        re[m] = cs[R.base[0] + 1];
        ++m;
      }
    } else {
      rb[m] = cs[c];
      re[m] = cs[c + 2];
      ++m;
    }
    for (int k = 1; k < R.n; ++k) {
      const int r = R.base[k];
      auto range = [&](int z0, int z1) {
        rb[m] = cs[r + z0];
        re[m] = cs[r + z1 + 1];
        ++m;
      };
      if (zr == 0) range(0, 0);
      else if (cz == 0) [[unlikely]] {
        range(0, 1);
        range(nz - 1, nz - 1);
      } else if (cz == nz - 1) [[unlikely]] {
        range(nz - 2, nz - 1);
        range(0, 0);
      } else {
        range(cz - 1, cz + 1);
      }
    }
    return m;
  };
  // Appends the list (the half stencil's forward hits) of every particle of cell c to out (at *len, growing out as
  // needed; counts[i] = its length), candidates in stencil order.
  auto scan_cell = [&](int c, int cz, const Rows& R, std::vector<std::uint32_t>& out, std::size_t& len_io) {
    const std::size_t b0 = cs[c], e0 = cs[c + 1];
    if (b0 == e0) return;  // a dilute gas leaves most cells empty
    std::size_t rb[18], re[18];
    [[maybe_unused]] bool wraps = true;
    const int m = half_stencil(c, cz, R, rb, re, wraps);
    std::size_t cand = 0, len = len_io;  // len in a register: the vector stores below may alias any memory
    for (int q = 0; q < m; ++q) cand += re[q] - rb[q];
    // room for every candidate of every particle of the cell, plus a vector's width of slack for full stores
    if (out.size() < len + (e0 - b0) * cand + 16) out.resize(std::max(2 * out.size(), len + (e0 - b0) * cand + 16));
#if defined(__AVX512F__) && defined(__AVX512VL__)
    // Eight candidates at a time under a mask, the hits compressed into a register and stored whole (the slack
    // absorbs the unused lanes): a stencil range holds one or two particles in a dilute gas, and this loop has no
    // data-dependent branch for the common range of at most 8. Same operations in the same order as the scalar
    // loop below (min_image, then d0 d0 + d1 d1 (+ d2 d2)), hence the same lists.
    // W: the stencil wraps (min_image needed); D3: three dimensions. Both known at compile time in the loop.
    auto scan_simd = [&](auto wrap_c, auto d3_c) {
      constexpr bool W = decltype(wrap_c)::value, D3 = decltype(d3_c)::value;
      const __m512d Lv = _mm512_set1_pd(L), hv = _mm512_set1_pd(hL), nhv = _mm512_set1_pd(-hL),
                    rl2v = _mm512_set1_pd(rl2);
      const __m256i iota = _mm256_set_epi32(7, 6, 5, 4, 3, 2, 1, 0);
      auto dif = [&](__m512d a, __m512d b) {  // min_image(a - b), or a - b where that is the same
        __m512d d = _mm512_sub_pd(a, b);
        if constexpr (W) {
          d = _mm512_mask_sub_pd(d, _mm512_cmp_pd_mask(d, hv, _CMP_GT_OQ), d, Lv);
          d = _mm512_mask_add_pd(d, _mm512_cmp_pd_mask(d, nhv, _CMP_LT_OQ), d, Lv);
        }
        return d;
      };
      const double* X0 = p.x[0].data();
      const double* X1 = p.x[1].data();
      const double* X2 = D3 ? p.x[2].data() : nullptr;
      std::uint32_t* o = out.data();
      for (std::size_t i = b0; i < e0; ++i) {
        const __m512d xi0 = _mm512_set1_pd(X0[i]), xi1 = _mm512_set1_pd(X1[i]),
                      xi2 = _mm512_set1_pd(D3 ? X2[i] : 0.0);
        const std::size_t start = len;
        for (int q = 0; q < m; ++q) {
          std::size_t j0 = q == 0 ? i + 1 : rb[q];
          if (j0 >= re[q]) continue;
          do {
            const std::size_t left = re[q] - j0;
            const std::size_t cnt = left < 8 ? left : 8;
            const __mmask8 lanes = static_cast<__mmask8>((1u << cnt) - 1u);
            const __m512d d0 = dif(xi0, _mm512_maskz_loadu_pd(lanes, X0 + j0));
            const __m512d d1 = dif(xi1, _mm512_maskz_loadu_pd(lanes, X1 + j0));
            __m512d r2 = _mm512_add_pd(_mm512_mul_pd(d0, d0), _mm512_mul_pd(d1, d1));
            if constexpr (D3) {
              const __m512d d2 = dif(xi2, _mm512_maskz_loadu_pd(lanes, X2 + j0));
              r2 = _mm512_add_pd(r2, _mm512_mul_pd(d2, d2));
            }
            const __m256i jv = _mm256_add_epi32(_mm256_set1_epi32(static_cast<int>(j0)), iota);
            const __mmask8 hit = _mm512_mask_cmp_pd_mask(lanes, r2, rl2v, _CMP_LT_OQ);
            _mm256_storeu_si256(reinterpret_cast<__m256i*>(o + len), _mm256_maskz_compress_epi32(hit, jv));
            len += static_cast<std::size_t>(__builtin_popcount(hit));
            j0 += 8;
          } while (j0 < re[q]);
        }
        counts[i] = static_cast<std::uint32_t>(len - start);
      }
    };
    {
      using T = std::true_type;
      using F = std::false_type;
      if (D == 3) wraps ? scan_simd(T{}, T{}) : scan_simd(F{}, T{});
      else wraps ? scan_simd(T{}, F{}) : scan_simd(F{}, F{});
      len_io = len;
      return;
    }
#endif
    for (std::size_t i = b0; i < e0; ++i) {
      const double xi0 = p.x[0][i], xi1 = p.x[1][i], xi2 = D == 3 ? p.x[2][i] : 0.0;
      const std::size_t start = len;
      for (int q = 0; q < m; ++q) {
        for (std::size_t j = q == 0 ? i + 1 : rb[q]; j < re[q]; ++j) {
          const double d0 = min_image(xi0 - p.x[0][j], L, hL), d1 = min_image(xi1 - p.x[1][j], L, hL);
          double r2 = d0 * d0 + d1 * d1;
          if (D == 3) {
            const double d2 = min_image(xi2 - p.x[2][j], L, hL);
            r2 += d2 * d2;
          }
          if (r2 < rl2) out[len++] = static_cast<std::uint32_t>(j);
        }
      }
      counts[i] = static_cast<std::uint32_t>(len - start);
    }
    len_io = len;
  };
  // One pass: each thread scans a contiguous run of owned cells (split by particle count), so its particles are
  // a contiguous index range and their forward hits, appended to a thread-local buffer, lie in particle order.
  // Owned cells are local cells [0, nl cpl) (slots 0..nl-1). (A particle never meets itself: only range 0 holds
  // its own cell, and it starts after the particle.)
  const int c_begin = 0, c_end = owned_cells;
  std::vector<std::vector<std::uint32_t>>& bufs = nl.thread_buffers;
  std::vector<std::pair<std::size_t, std::size_t>> range;  // the particles whose lists are in bufs[t]
#pragma omp parallel
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
#pragma omp single
    {
      bufs.resize(nt);
      range.resize(nt);
    }
    // this thread's cells: those whose first particle index falls in its share of [0, n)
    const std::size_t lo = team_cut(n, t, nt), hi = team_cut(n, t + 1, nt);
    auto first_cell_at = [&](std::size_t idx) {
      int l = c_begin, h = c_end;  // first cell c with cell_start[c] >= idx (owned starts are monotone)
      while (l < h) {
        const int mid = (l + h) / 2;
        if (nl.cell_start[mid] < idx) l = mid + 1;
        else h = mid;
      }
      return l;
    };
    const int cb = t == 0 ? c_begin : first_cell_at(lo), ce = t == nt - 1 ? c_end : first_cell_at(hi);
    range[t] = {cs[cb], cs[ce]};
    std::vector<std::uint32_t>& out = bufs[t];
    std::size_t len = 0;
    // first guess of the size: the previous lists' share and 10% (the buffer grows by doubling if it is too small)
    out.resize(static_cast<std::size_t>(1.1 * per_particle * static_cast<double>(hi - lo)) + 64);
    for (int c = cb; c < ce;) {  // row by row: (lx, cy) and the rows of the stencil once per row
      const int row = c / nz, row_end = std::min(ce, (row + 1) * nz);
      const Rows R = rows_of(c / cpl + 1, row % ny);
      for (; c < row_end; ++c) scan_cell(c, c - row * nz, R, out, len);
    }
    out.resize(len);
  }
  // bufs[t] holds the forward hits of thread t's particles, counts[i] of them for particle i. An owned
  // hit j of i is also an entry of j's list: count those (back[j]), lay the lists out, copy each particle's forward
  // hits to the front of its list and fill the backward ones from its end (atomically: another thread's particle
  // may name it), then sort every list by id. The lists come out the same as the full stencil's.
  std::vector<std::uint32_t> back(n, 0), fwd(counts, counts + n);
  const int nbuf = static_cast<int>(bufs.size());
#pragma omp parallel for schedule(static, 1)
  for (int t = 0; t < nbuf; ++t)
    for (const std::uint32_t j : bufs[static_cast<std::size_t>(t)])
      if (j < n) {
        if (nbuf > 1) std::atomic_ref<std::uint32_t>(back[j]).fetch_add(1, std::memory_order_relaxed);
        else ++back[j];
      }
  // offsets (a prefix sum per thread range, then across them), then back[j] := where j's backward entries begin
  // (after its forward ones)
  std::vector<std::size_t> part(static_cast<std::size_t>(nbuf) + 1, 0);
#pragma omp parallel for schedule(static, 1)
  for (int t = 0; t < nbuf; ++t) {
    std::size_t sum = 0;
    for (std::size_t i = range[static_cast<std::size_t>(t)].first; i < range[static_cast<std::size_t>(t)].second; ++i)
      sum += fwd[i] + back[i];
    part[static_cast<std::size_t>(t) + 1] = sum;
  }
  for (int t = 0; t < nbuf; ++t) part[static_cast<std::size_t>(t) + 1] += part[static_cast<std::size_t>(t)];
#pragma omp parallel for schedule(static, 1)
  for (int t = 0; t < nbuf; ++t) {
    std::uint32_t run = static_cast<std::uint32_t>(part[static_cast<std::size_t>(t)]);
    for (std::size_t i = range[static_cast<std::size_t>(t)].first; i < range[static_cast<std::size_t>(t)].second; ++i) {
      nl.offset[i] = run;
      run += fwd[i] + back[i];
      back[i] = nl.offset[i] + fwd[i];
    }
  }
  nl.offset[n] = static_cast<std::uint32_t>(part.back());
  nl.index.resize(nl.offset[n]);
  std::uint32_t* idx = nl.index.data();
  const std::uint32_t* off = nl.offset.data();
#pragma omp parallel
  {
#pragma omp for schedule(static, 1)
    for (int t = 0; t < nbuf; ++t) {  // forward hits to the front of each list
      const std::uint32_t* h = bufs[static_cast<std::size_t>(t)].data();
      for (std::size_t i = range[static_cast<std::size_t>(t)].first; i < range[static_cast<std::size_t>(t)].second; ++i)
        for (std::uint32_t q = 0; q < fwd[i]; ++q) idx[off[i] + q] = *h++;
    }
#pragma omp for schedule(static, 1)
    for (int t = 0; t < nbuf; ++t) {  // each owned forward hit j of i: i into j's list
      const std::uint32_t* h = bufs[static_cast<std::size_t>(t)].data();
      for (std::size_t i = range[static_cast<std::size_t>(t)].first; i < range[static_cast<std::size_t>(t)].second; ++i)
        for (std::uint32_t q = 0; q < fwd[i]; ++q) {
          const std::uint32_t j = *h++;
          if (j >= n) continue;
          const std::uint32_t at = nbuf > 1 ? std::atomic_ref<std::uint32_t>(back[j]).fetch_add(1, std::memory_order_relaxed)
                                            : back[j]++;
          idx[at] = static_cast<std::uint32_t>(i);
        }
    }
#pragma omp for schedule(static, 1)
    for (int t = 0; t < nbuf; ++t) std::vector<std::uint32_t>().swap(bufs[static_cast<std::size_t>(t)]);
#pragma omp for schedule(dynamic, 1024)
    for (std::size_t i = 0; i < n; ++i)  // every list by id
      if (off[i + 1] - off[i] > 1)
        std::sort(idx + off[i], idx + off[i + 1], [&](std::uint32_t x, std::uint32_t y) { return p.id[x] < p.id[y]; });
  }
}

void entry_bounds(const Particles& p, double L, NeighborLists& nl, const EntryBounds& eb, std::uint16_t* wake_key) {
  const std::size_t n = p.nlocal;
  const int D = p.dim;
  const double hL = 0.5 * L;
  const std::uint32_t* off = nl.offset.data();
  const std::uint32_t* idx = nl.index.data();
  nl.gap.resize(nl.index.size());
  float* gap = nl.gap.data();
  if (eb.flight) nl.flight.resize(nl.index.size());
  std::uint16_t* fl = nl.flight.data();
  auto key_of = [&](double g) {
    return g < eb.wake_h ? std::uint16_t{0}
                         : static_cast<std::uint16_t>(std::min<double>(eb.buckets - 1, std::floor(g / eb.wake_h)));
  };
#pragma omp parallel
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    const std::size_t lo = team_cut(n, t, nt), hi = team_cut(n, t + 1, nt);
    std::size_t i0 = lo;
#if defined(__AVX512F__) && defined(__AVX512VL__) && defined(__AVX512BW__)
    // Eight entries at a time: blocks of particles, each entry's owner in own[], the owner's and the neighbour's x
    // (and v) gathered; the half gaps go to gqb[] for the per-particle minimum.
    {
      constexpr std::size_t kBlock = 512;  // entries per block (a particle's list may make a block longer)
      std::vector<std::uint32_t> own;
      std::vector<double> gqb;
      const double* X[3] = {p.x[0].data(), p.x[1].data(), D == 3 ? p.x[2].data() : nullptr};
      const double* V[3] = {p.v[0].data(), p.v[1].data(), D == 3 ? p.v[2].data() : nullptr};
      const __m512d Lv = _mm512_set1_pd(L), hv = _mm512_set1_pd(hL), nhv = _mm512_set1_pd(-hL),
                    trv = _mm512_set1_pd(eb.two_r), mgv = _mm512_set1_pd(eb.margin), halfv = _mm512_set1_pd(0.5),
                    dtv = _mm512_set1_pd(eb.dt), rho2v = _mm512_set1_pd(eb.rho2), zero = _mm512_setzero_pd(),
                    big = _mm512_set1_pd(1e300), shrink = _mm512_set1_pd(1.0 - 1e-6), one = _mm512_set1_pd(1.0),
                    cap = _mm512_set1_pd(65535.0);
      const __m256i nv = _mm256_set1_epi32(static_cast<int>(n));
      while (i0 < hi) {
        std::size_t i1 = i0;
        while (i1 < hi && off[i1] - off[i0] < kBlock) ++i1;
        const std::size_t qb = off[i0], m = off[i1] - qb;
        own.resize(m + 8);
        gqb.resize(m + 8);
        // each entry's owner without a loop per list (list lengths 0, 1, 2 at random mispredict): mark where each
        // list starts (in index order, so a list's owner overwrites the empty lists before it), then a running max
        std::fill(own.begin(), own.begin() + static_cast<std::ptrdiff_t>(m + 1), 0u);
        for (std::size_t i = i0; i < i1; ++i) own[off[i] - qb] = static_cast<std::uint32_t>(i);
        std::uint32_t run = static_cast<std::uint32_t>(i0);
        for (std::size_t q = 0; q < m; ++q) {
          run = own[q] > run ? own[q] : run;
          own[q] = run;
        }
        for (std::size_t c = 0; c < m; c += 8) {
          const std::size_t cnt = m - c < 8 ? m - c : 8;
          const __mmask8 lanes = static_cast<__mmask8>((1u << cnt) - 1u);
          const __m256i iv = _mm256_maskz_loadu_epi32(lanes, own.data() + c);
          const __m256i jv = _mm256_maskz_loadu_epi32(lanes, idx + qb + c);
          __m512d d[3], r2 = zero;
          for (int k = 0; k < D; ++k) {
            const __m512d xi = _mm512_mask_i32gather_pd(zero, lanes, iv, X[k], 8);
            const __m512d xj = _mm512_mask_i32gather_pd(zero, lanes, jv, X[k], 8);
            __m512d dk = _mm512_sub_pd(xi, xj);  // min_image
            dk = _mm512_mask_sub_pd(dk, _mm512_cmp_pd_mask(dk, hv, _CMP_GT_OQ), dk, Lv);
            dk = _mm512_mask_add_pd(dk, _mm512_cmp_pd_mask(dk, nhv, _CMP_LT_OQ), dk, Lv);
            d[k] = dk;
            r2 = k == 0 ? _mm512_mul_pd(dk, dk) : _mm512_add_pd(r2, _mm512_mul_pd(dk, dk));
          }
          const __m512d gq =
              _mm512_sub_pd(_mm512_mul_pd(halfv, _mm512_sub_pd(_mm512_maskz_sqrt_pd(0xFF, r2), trv)), mgv);
          _mm512_mask_storeu_pd(gqb.data() + c, lanes, gq);
          _mm256_mask_storeu_ps(gap + qb + c, lanes,
                                _mm512_maskz_cvt_roundpd_ps(0xFF, gq, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC));
          if (!eb.flight) continue;
          __m512d a2 = zero, b = zero, c0 = zero;
          for (int k = 0; k < D; ++k) {
            const __m512d vi = _mm512_mask_i32gather_pd(zero, lanes, iv, V[k], 8);
            const __m512d vj = _mm512_mask_i32gather_pd(zero, lanes, jv, V[k], 8);
            const __m512d w = _mm512_sub_pd(_mm512_mul_pd(vi, dtv), _mm512_mul_pd(vj, dtv));
            a2 = k == 0 ? _mm512_mul_pd(w, w) : _mm512_add_pd(a2, _mm512_mul_pd(w, w));
            b = k == 0 ? _mm512_mul_pd(d[k], w) : _mm512_add_pd(b, _mm512_mul_pd(d[k], w));
            c0 = k == 0 ? _mm512_mul_pd(d[k], d[k]) : _mm512_add_pd(c0, _mm512_mul_pd(d[k], d[k]));
          }
          c0 = _mm512_sub_pd(c0, rho2v);
          const __m512d disc = _mm512_sub_pd(_mm512_mul_pd(b, b), _mm512_mul_pd(a2, c0));
          const __m512d ns = _mm512_div_pd(c0, _mm512_sub_pd(_mm512_maskz_sqrt_pd(0xFF, _mm512_maskz_max_pd(0xFF, disc, zero)), b));
          const __mmask8 root = _mm512_cmp_pd_mask(b, zero, _CMP_LT_OQ) & _mm512_cmp_pd_mask(disc, zero, _CMP_GE_OQ);
          __m512d first = _mm512_mask_blend_pd(root, big, ns);
          first = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(c0, zero, _CMP_GT_OQ), zero, first);
          __m512d lo = _mm512_sub_pd(_mm512_maskz_roundscale_pd(0xFF, _mm512_mul_pd(first, shrink), _MM_FROUND_TO_NEG_INF), one);
          lo = _mm512_maskz_max_pd(0xFF, lo, zero);  // (vmaxpd gives its second operand for a NaN: 0)
          lo = _mm512_maskz_min_pd(0xFF, lo, cap);
          __m256i s32 = _mm512_maskz_cvttpd_epi32(0xFF, lo);
          // a ghost neighbour: 0
          s32 = _mm256_mask_blend_epi32(_mm256_cmpge_epu32_mask(jv, nv), s32, _mm256_setzero_si256());
          _mm_mask_storeu_epi16(fl + qb + c, lanes, _mm256_cvtepi32_epi16(s32));
        }
        // each particle's nearest entry: a running minimum per owner, then the keys (empty lists: buckets)
        double* near = gqb.data();  // reused in place: near[q] = the minimum of the owner's entries up to q
        for (std::size_t q = 1; q < m; ++q)
          near[q] = own[q] == own[q - 1] && near[q - 1] < near[q] ? near[q - 1] : near[q];
        for (std::size_t i = i0; i < i1; ++i) {
          const bool empty = off[i + 1] == off[i];
          const double g = near[(empty ? off[i] + 1 : off[i + 1]) - qb - 1];
          const std::uint16_t k = key_of(g);
          wake_key[i] = empty ? static_cast<std::uint16_t>(eb.buckets) : k;
        }
        i0 = i1;
      }
    }
#endif
    for (std::size_t i = i0; i < hi; ++i) {  // (all of them without AVX-512)
      if (off[i + 1] == off[i]) {
        wake_key[i] = static_cast<std::uint16_t>(eb.buckets);
        continue;
      }
      double g = INFINITY;
      for (std::uint32_t q = off[i]; q < off[i + 1]; ++q) {
        const std::uint32_t j = idx[q];
        double r0[3] = {0, 0, 0}, r2 = 0;
        for (int k = 0; k < D; ++k) {
          r0[k] = min_image(p.x[k][i] - p.x[k][j], L, hL);
          r2 += r0[k] * r0[k];
        }
        gap[q] = gap_bound_of(r2, eb.two_r, eb.margin);
        const double gq = half_gap(r2, eb.two_r, eb.margin);
        g = gq < g ? gq : g;
        if (!eb.flight) continue;
        if (j >= n) {
          fl[q] = 0;
          continue;
        }
        double w[3] = {0, 0, 0};
        for (int k = 0; k < D; ++k) w[k] = p.v[k][i] * eb.dt - p.v[k][j] * eb.dt;
        fl[q] = D == 3 ? free_flight_steps<3>(r0, w, eb.rho2) : free_flight_steps<2>(r0, w, eb.rho2);
      }
      wake_key[i] = key_of(g);
    }
  }
}

void partition_by_key(Particles& p, NeighborLists& nl, std::size_t b, std::size_t e, const std::uint16_t* key,
                      int nkeys, std::size_t* starts, std::vector<std::uint32_t>& order,
                      std::vector<double>& scratch, bool accel_live) {
  const std::size_t n = p.nlocal, m = e - b;
  // A stable counting sort on the threads: [b, e) in C chunks (fixed, so the two passes below agree whichever thread
  // runs which chunk), counted per chunk; chunk c's particles of key k land after those of the earlier chunks.
  const std::size_t C = static_cast<std::size_t>(std::max(1, omp_get_max_threads()));
  const std::size_t K = static_cast<std::size_t>(nkeys);
  std::vector<std::size_t> pos(C * K, 0);  // counts per (chunk, key), then where each chunk's group begins
  const int Ci = static_cast<int>(C);
  auto chunk = [&](std::size_t c) {
    const int ci = static_cast<int>(c);
    return std::pair{b + team_cut(m, ci, Ci), b + team_cut(m, ci + 1, Ci)};
  };
  bool sorted = true;
#pragma omp parallel for schedule(static) reduction(&& : sorted)
  for (std::size_t c = 0; c < C; ++c) {
    const auto [lo, hi] = chunk(c);
    std::size_t* cnt = pos.data() + c * K;
    for (std::size_t i = lo; i < hi; ++i) {
      ++cnt[key[i]];
      if (i > b && key[i - 1] > key[i]) sorted = false;
    }
  }
  starts[0] = b;
  for (std::size_t k = 0; k < K; ++k) {
    std::size_t at = starts[k];
    for (std::size_t c = 0; c < C; ++c) {
      const std::size_t here = pos[c * K + k];
      pos[c * K + k] = at - b;
      at += here;
    }
    starts[k + 1] = at;
  }
  if (sorted) return;  // nothing moves
  order.resize(std::max(order.size(), 2 * m));  // [0, m): new position - b -> old index
  std::uint32_t* where = order.data() + m;  // old index - b -> new index
  std::uint32_t* ord = order.data();
  // the lists in the new order, their entries renumbered: new offsets o2 by a prefix sum over the same chunks
  const std::uint32_t* off = nl.offset.data();
  auto old_of = [&](std::size_t i) -> std::size_t { return i >= b && i < e ? ord[i - b] : i; };  // new -> old
  std::vector<std::uint32_t>& o2 = nl.offset_scratch;
  o2.resize(n + 1);
  o2[0] = 0;
  std::vector<std::uint32_t> part(C + 1, 0);  // entries in each chunk of [0, n), then the chunk's first offset
  auto nchunk = [&](std::size_t c) {
    const int ci = static_cast<int>(c);
    return std::pair{team_cut(n, ci, Ci), team_cut(n, ci + 1, Ci)};
  };
#pragma omp parallel
  {
#pragma omp for schedule(static)
    for (std::size_t c = 0; c < C; ++c) {
      const auto [lo, hi] = chunk(c);
      std::size_t* fill = pos.data() + c * K;
      for (std::size_t i = lo; i < hi; ++i) ord[fill[key[i]]++] = static_cast<std::uint32_t>(i);
    }
#pragma omp for schedule(static)
    for (std::size_t q = 0; q < m; ++q) where[ord[q] - b] = static_cast<std::uint32_t>(b + q);
    if (C > 1) {  // (one chunk needs no chunk sums: part[0] = 0 is its start)
#pragma omp for schedule(static)
    for (std::size_t c = 0; c < C; ++c) {
      const auto [lo, hi] = nchunk(c);
      std::uint32_t sum = 0;
      for (std::size_t i = lo; i < hi; ++i) {
        const std::size_t old = old_of(i);
        sum += off[old + 1] - off[old];
      }
      part[c + 1] = sum;
    }
#pragma omp single
    for (std::size_t c = 0; c < C; ++c) part[c + 1] += part[c];
    }
#pragma omp for schedule(static)
    for (std::size_t c = 0; c < C; ++c) {
      const auto [lo, hi] = nchunk(c);
      std::uint32_t at = part[c];
      for (std::size_t i = lo; i < hi; ++i) {
        const std::size_t old = old_of(i);
        at += off[old + 1] - off[old];
        o2[i + 1] = at;
      }
    }
  }
  // The entries first, then the gaps (which follow their entries), each old array freed as soon as it is copied:
  // at most one array of the lists exists twice (peak memory), for one more pass over the offsets.
  {
    const std::uint32_t* idx = nl.index.data();
    std::vector<std::uint32_t>& i2 = nl.index_scratch;
    i2.resize(nl.index.size());
#pragma omp parallel for schedule(static, 1)
    for (std::size_t c = 0; c < C; ++c) {
      const auto [lo, hi] = nchunk(c);
      for (std::size_t i = lo; i < hi; ++i) {
        const std::size_t old = old_of(i);
        std::uint32_t at = o2[i];
        for (std::uint32_t q = off[old]; q < off[old + 1]; ++q, ++at) {
          const std::uint32_t j = idx[q];
          i2[at] = j >= b && j < e ? where[j - b] : j;
        }
      }
    }
    nl.index.swap(i2);
    std::vector<std::uint32_t>().swap(i2);
  }
  // the per-entry arrays (gaps, free-flight steps) follow their entries, one at a time
  auto move_entries = [&](auto& arr, auto& scratch) {
    if (arr.empty()) return;
    const auto* src = arr.data();
    scratch.resize(arr.size());
#pragma omp parallel for schedule(static, 1)
    for (std::size_t c = 0; c < C; ++c) {
      const auto [lo, hi] = nchunk(c);
      for (std::size_t i = lo; i < hi; ++i) {
        const std::size_t old = old_of(i);
        std::copy(src + off[old], src + off[old + 1], scratch.data() + o2[i]);
      }
    }
    arr.swap(scratch);
    std::remove_reference_t<decltype(scratch)>().swap(scratch);
  };
  move_entries(nl.gap, nl.gap_scratch);
  move_entries(nl.flight, nl.flight_scratch);
  nl.offset.swap(o2);
  std::vector<std::uint32_t>().swap(o2);
  permute_owned(p, order.data(), b, m, scratch, accel_live);
}

}  // namespace granular
