// The neighbour-list build: build_neighbor_lists, a half-stencil scan of the cells (AVX-512 or scalar) whose hits
// are written into both particles' lists, each list then sorted by id.
#include "kernels/neighbor_lists.hpp"
#include "kernels/task_loop.hpp"

#include <algorithm>
#include <atomic>
#include <stdexcept>
#include <type_traits>
#include <utility>
#include <omp.h>
#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "kernels/contact.hpp"

namespace granular {

void build_neighbor_lists(const Particles& p, const CellGrid& g, double rlist, NeighborLists& nl,
                          std::vector<std::uint32_t>* scratch) {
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
  // room_c: the caller made sure out has room for all the cell's candidates (see the row loop below).
  auto scan_cell = [&](auto room_c, int c, int cz, const Rows& R, std::vector<std::uint32_t>& out, std::size_t& len_io) {
    const std::size_t b0 = cs[c], e0 = cs[c + 1];
    if (b0 == e0) return;  // a dilute gas leaves most cells empty
    std::size_t rb[18], re[18];
    [[maybe_unused]] bool wraps = true;
    const int m = half_stencil(c, cz, R, rb, re, wraps);
    std::size_t len = len_io;  // len in a register: the vector stores below may alias any memory
    if constexpr (!decltype(room_c)::value) {
      std::size_t cand = 0;
      for (int q = 0; q < m; ++q) cand += re[q] - rb[q];
      // room for every candidate of every particle of the cell, plus a vector's width of slack for full stores
      if (out.size() < len + (e0 - b0) * cand + 16) out.resize(std::max(2 * out.size(), len + (e0 - b0) * cand + 16));
    }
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
          // One masked pass even over an empty range (a zero mask loads nothing): about half the ranges of a dilute
          // gas are empty, and a branch on that is mispredicted often.
          std::size_t j0 = q == 0 ? i + 1 : rb[q];
          const std::size_t e = re[q];  // j0 <= e: i lies in range 0, and rb <= re
          do {
            const std::size_t left = e - j0;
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
          } while (j0 < e);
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
  // One pass in parts: each part scans a contiguous run of owned cells (split by particle count), so its particles
  // are a contiguous index range and their forward hits, appended to a buffer of the part's own, lie in particle
  // order. Owned cells are local cells [0, nl cpl) (slots 0..nl-1). (A particle never meets itself: only range 0
  // holds its own cell, and it starts after the particle.)
  const int c_begin = 0, c_end = owned_cells;
  std::vector<std::vector<std::uint32_t>>& bufs = nl.thread_buffers;
  const int nbuf = loop_parts(n);
  bufs.resize(static_cast<std::size_t>(nbuf));
  std::vector<std::pair<std::size_t, std::size_t>> range(static_cast<std::size_t>(nbuf));  // the particles of bufs[t]
  auto first_cell_at = [&](std::size_t idx) {
    int l = c_begin, h = c_end;  // first cell c with cell_start[c] >= idx (owned starts are monotone)
    while (l < h) {
      const int mid = (l + h) / 2;
      if (nl.cell_start[mid] < idx) l = mid + 1;
      else h = mid;
    }
    return l;
  };
  task_loop(nbuf, [&](int t) {
    // this part's cells: those whose first particle index falls in its share of [0, n)
    const std::size_t lo = part_cut(n, t, nbuf), hi = part_cut(n, t + 1, nbuf);
    const int cb = t == 0 ? c_begin : first_cell_at(lo), ce = t == nbuf - 1 ? c_end : first_cell_at(hi);
    range[static_cast<std::size_t>(t)] = {cs[cb], cs[ce]};
    std::vector<std::uint32_t>& out = bufs[static_cast<std::size_t>(t)];
    std::size_t len = 0;
    // first guess of the size: the previous lists' share with some headroom (the buffer grows by doubling if it is
    // too small)
    out.resize(static_cast<std::size_t>(1.1 * per_particle * static_cast<double>(hi - lo)) + 64);
    for (int c = cb; c < ce;) {  // row by row: (lx, cy) and the rows of the stencil once per row
      const int row = c / nz, row_end = std::min(ce, (row + 1) * nz);
      const Rows R = rows_of(c / cpl + 1, row % ny);
      // No cell of the row has more candidates than all the particles of its stencil rows: where out has room for
      // that many for each particle of the row, its cells skip their own count (most rows of a gas).
      std::size_t sten = 0;
      for (int k = 0; k < R.n; ++k) sten += cs[R.base[k] + nz] - cs[R.base[k]];
      if (out.size() >= len + static_cast<std::size_t>(cs[row_end] - cs[c]) * sten + 16)
        for (; c < row_end; ++c) scan_cell(std::true_type{}, c, c - row * nz, R, out, len);
      else
        for (; c < row_end; ++c) scan_cell(std::false_type{}, c, c - row * nz, R, out, len);
    }
    out.resize(len);
  });
  // bufs[t] holds the forward hits of thread t's particles, counts[i] of them for particle i. An owned
  // hit j of i is also an entry of j's list: count those (back[j]), lay the lists out, copy each particle's forward
  // hits to the front of its list and fill the backward ones from its end (atomically: another thread's particle
  // may name it), then sort every list by id. The lists come out the same as the full stencil's.
  std::vector<std::uint32_t> own;
  std::vector<std::uint32_t>& two = scratch ? *scratch : own;
  two.resize(std::max(two.size(), 2 * n));
  std::uint32_t* back = two.data();
  std::uint32_t* fwd = two.data() + n;
  std::fill(back, back + n, 0u);
  std::copy(counts, counts + n, fwd);
  task_loop(nbuf, [&](int t) {
    for (const std::uint32_t j : bufs[static_cast<std::size_t>(t)])
      if (j < n) {
        if (nbuf > 1) std::atomic_ref<std::uint32_t>(back[j]).fetch_add(1, std::memory_order_relaxed);
        else ++back[j];
      }
  });
  // offsets (a prefix sum per part, then across them), then back[j] := where j's backward entries begin (after its
  // forward ones)
  std::vector<std::size_t> part(static_cast<std::size_t>(nbuf) + 1, 0);
  task_loop(nbuf, [&](int t) {
    std::size_t sum = 0;
    for (std::size_t i = range[static_cast<std::size_t>(t)].first; i < range[static_cast<std::size_t>(t)].second; ++i)
      sum += fwd[i] + back[i];
    part[static_cast<std::size_t>(t) + 1] = sum;
  });
  for (int t = 0; t < nbuf; ++t) part[static_cast<std::size_t>(t) + 1] += part[static_cast<std::size_t>(t)];
  task_loop(nbuf, [&](int t) {
    std::uint32_t run = static_cast<std::uint32_t>(part[static_cast<std::size_t>(t)]);
    for (std::size_t i = range[static_cast<std::size_t>(t)].first; i < range[static_cast<std::size_t>(t)].second; ++i) {
      nl.offset[i] = run;
      run += fwd[i] + back[i];
      back[i] = nl.offset[i] + fwd[i];
    }
  });
  nl.offset[n] = static_cast<std::uint32_t>(part.back());
  nl.index.resize(nl.offset[n]);
  std::uint32_t* idx = nl.index.data();
  const std::uint32_t* off = nl.offset.data();
  // each part's forward hits to the front of its particles' lists, and each owned forward hit j of i: i into j's
  // list (from its end, atomically: another part's particle may name j); then the part's buffer is spent. Hit by
  // hit, each one's owner from a mark at the start of every particle's hits and a running maximum (no loop per
  // particle: 0, 1 or 2 hits at random mispredict), in blocks of particles with about kBlock hits (a bounded array
  // of marks).
  task_loop(nbuf, [&](int t) {
    constexpr std::size_t kBlock = 4096;
    std::vector<std::uint32_t>& buf = bufs[static_cast<std::size_t>(t)];
    const auto [r0, r1] = range[static_cast<std::size_t>(t)];
    std::vector<std::uint32_t> own(kBlock + 1);
    std::size_t h0 = 0;  // the block's first hit
    for (std::size_t i0 = r0; i0 < r1;) {
      std::size_t i1 = i0 + 1, h1 = h0 + fwd[i0];  // the block: particles [i0, i1), hits [h0, h1)
      while (i1 < r1 && h1 + fwd[i1] - h0 <= kBlock) h1 += fwd[i1++];
      const std::size_t mh = h1 - h0;
      if (own.size() < mh + 1) own.resize(mh + 1);
      std::size_t c = 0;
      for (std::size_t i = i0; i < i1; ++i) {  // (a particle with hits overwrites the marks of those without before it)
        own[c] = static_cast<std::uint32_t>(i);
        c += fwd[i];
      }
      std::uint32_t run = static_cast<std::uint32_t>(i0), first = 0;  // the owner, and where its hits begin
      for (std::size_t q = 0; q < mh; ++q) {
        const bool next = own[q] > run;
        run = next ? own[q] : run;
        first = next ? static_cast<std::uint32_t>(q) : first;
        const std::uint32_t j = buf[h0 + q];
        idx[off[run] + (static_cast<std::uint32_t>(q) - first)] = j;
        if (j >= n) continue;
        const std::uint32_t at = nbuf > 1 ? std::atomic_ref<std::uint32_t>(back[j]).fetch_add(1, std::memory_order_relaxed)
                                          : back[j]++;
        idx[at] = run;
      }
      i0 = i1;
      h0 = h1;
    }
    std::vector<std::uint32_t>().swap(buf);
  });
  task_ranges(n, [&](std::size_t i0, std::size_t i1) {  // every list by id
    for (std::size_t i = i0; i < i1; ++i)
      if (off[i + 1] - off[i] > 1)
        std::sort(idx + off[i], idx + off[i + 1], [&](std::uint32_t x, std::uint32_t y) { return p.id[x] < p.id[y]; });
  });
}

}  // namespace granular
