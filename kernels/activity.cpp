// The activity pass of a rebuild: each list entry's gap bound and free-flight steps and each particle's wake key
// (entry_bounds, AVX-512 or scalar), the keys raised by both ends' own steps (pair_wake_keys), and the stable
// partition of the owned particles by key (partition_by_key).
#include "kernels/activity.hpp"
#include "kernels/cells_detail.hpp"
#include "kernels/task_loop.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <utility>
#include <omp.h>
#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "kernels/contact.hpp"
#include "kernels/force.hpp"

namespace granular {

void entry_bounds(const Particles& p, double L, NeighborLists& nl, const EntryBounds& eb, std::uint16_t* wake_key,
                  std::uint16_t* least_flight) {
  const std::size_t n = p.nlocal;
  const int D = p.dim;
  const double hL = 0.5 * L;
  const std::uint32_t* off = nl.offset.data();
  const std::uint32_t* idx = nl.index.data();
  const bool bounds = eb.bounds, flight = eb.bounds && eb.flight, keys = wake_key != nullptr,
             least = flight && least_flight != nullptr;
  if (bounds) nl.gap.resize(nl.index.size());
  float* gap = nl.gap.data();
  if (flight) nl.flight.resize(nl.index.size());
  std::uint16_t* fl = nl.flight.data();
  const double* V[3] = {p.v[0].data(), p.v[1].data(), D == 3 ? p.v[2].data() : nullptr};
  auto key_r2 = [&](double r2, double own) {  // the key of a particle whose nearest entry is at squared distance r2
    const double g = wake_gap(r2, own, eb.two_r, eb.margin);
    return g < eb.wake_h ? std::uint16_t{0}
                         : static_cast<std::uint16_t>(std::min<double>(eb.buckets, std::floor(g / eb.wake_h)));
  };
  auto own_of = [&](std::size_t i) { return own_share(V, i, D, eb.dt, eb.step); };
#if defined(__AVX512F__) && defined(__AVX512VL__) && defined(__AVX512BW__)
  // A particle's key is a monotone function of its least r2 (key_r2 is), so it is the number of
  // thresholds thr[k - 1] (k = 1 .. buckets: the least r2 whose key is at least k, found by bisection over the
  // doubles) at or below that r2: the same keys without a square root and a division per particle.
  double thr[16];
  std::fill(thr, thr + 16, INFINITY);
  // (with own shares below 1 the keys differ per particle: key_r2 for each)
  const bool by_thr = keys && eb.buckets >= 1 && eb.buckets <= 16 && !(eb.step > 0.0);
  if (by_thr) {
    auto from_bits = [](std::uint64_t b) {
      double d;
      std::memcpy(&d, &b, sizeof d);
      return d;
    };
    std::uint64_t inf_bits;
    const double inf = INFINITY;
    std::memcpy(&inf_bits, &inf, sizeof inf_bits);
    for (int k = 1; k <= eb.buckets; ++k) {
      std::uint64_t lo = 0, hi = inf_bits;  // key_r2(+0) < k <= key_r2(inf) = buckets (g(0) < 0)
      if (key_r2(0.0, 1.0) >= k) hi = 0;
      while (hi - lo > 1) {
        const std::uint64_t mid = lo + (hi - lo) / 2;
        (key_r2(from_bits(mid), 1.0) >= k ? hi : lo) = mid;
      }
      thr[k - 1] = from_bits(hi);
    }
  }
#endif
  task_ranges(n, [&](std::size_t lo, std::size_t hi) {
    std::size_t i0 = lo;
#if defined(__AVX512F__) && defined(__AVX512VL__) && defined(__AVX512BW__)
    // Eight entries at a time: blocks of particles, each entry's owner in own[], the owner's and the neighbour's x
    // (and v) gathered; the squared distances go to gqb[] for the per-particle minimum (wake_gap is monotone in r2, so
    // the nearest entry's is that of the least r2: one square root per particle).
    {
      constexpr std::uint32_t kBlock = 512;  // entries per block (a particle's list may make a block longer)
      std::vector<std::uint32_t> own;
      std::vector<double> gqb;
      std::vector<std::uint32_t> gfl;  // the running minimum of the flight steps (32-bit: gathered)
      const double* X[3] = {p.x[0].data(), p.x[1].data(), D == 3 ? p.x[2].data() : nullptr};
      const __m512d Lv = _mm512_set1_pd(L), hv = _mm512_set1_pd(hL), nhv = _mm512_set1_pd(-hL),
                    trv = _mm512_set1_pd(eb.two_r), mgv = _mm512_set1_pd(eb.margin), halfv = _mm512_set1_pd(0.5),
                    dtv = _mm512_set1_pd(eb.dt), rho2v = _mm512_set1_pd(eb.rho2), zero = _mm512_setzero_pd(),
                    big = _mm512_set1_pd(1e300), shrink = _mm512_set1_pd(1.0 - 1e-6), one = _mm512_set1_pd(1.0),
                    cap = _mm512_set1_pd(65535.0);
      const __m256i nv = _mm256_set1_epi32(static_cast<int>(n));
      while (i0 < hi) {
        const std::size_t i1 = list_block_end(off, i0, hi, kBlock);
        const std::size_t qb = off[i0], m = off[i1] - qb;
        own.resize(m + 8);
        gqb.resize(m + 8);
        if (least) gfl.resize(m + 8);
        list_owners(off, i0, i1, own.data());  // each entry's owner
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
          if (keys) _mm512_mask_storeu_pd(gqb.data() + c, lanes, r2);
          if (!bounds) continue;
          const __m512d gq =
              _mm512_sub_pd(_mm512_mul_pd(halfv, _mm512_sub_pd(_mm512_maskz_sqrt_pd(0xFF, r2), trv)), mgv);
          _mm256_mask_storeu_ps(gap + qb + c, lanes,
                                _mm512_maskz_cvt_roundpd_ps(0xFF, gq, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC));
          if (!flight) continue;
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
        if (least) {  // each particle's least free-flight steps: a running minimum per owner (empty lists: 65535)
          const std::uint16_t* f = fl + qb;
          std::uint32_t run = 65535;
          for (std::size_t q = 0; q < m; ++q) {
            run = q > 0 && own[q] == own[q - 1] && run < f[q] ? run : f[q];
            gfl[q] = run;
          }
          // the minimum at each list's last entry, eight particles at a time (no branch on the empty lists)
          std::size_t i = i0;
          const __m256i qb1 = _mm256_set1_epi32(static_cast<int>(qb + 1)), none = _mm256_set1_epi32(65535);
          for (; i + 8 <= i1; i += 8) {
            const __m256i o0 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(off + i));
            const __m256i o1 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(off + i + 1));
            const __mmask8 full = _mm256_cmpneq_epu32_mask(o0, o1);
            const __m256i v = _mm256_mmask_i32gather_epi32(none, full, _mm256_sub_epi32(o1, qb1), gfl.data(), 4);
            _mm_storeu_si128(reinterpret_cast<__m128i*>(least_flight + i), _mm256_cvtepi32_epi16(v));
          }
          for (; i < i1; ++i)
            least_flight[i] = off[i + 1] == off[i] ? std::uint16_t{65535} : static_cast<std::uint16_t>(gfl[off[i + 1] - qb - 1]);
        }
        // each particle's nearest entry: a running minimum per owner, then the keys (empty lists: buckets)
        if (!keys) {
          i0 = i1;
          continue;
        }
        double* near = gqb.data();  // reused in place: near[q] = the minimum of the owner's entries up to q
        for (std::size_t q = 1; q < m; ++q)
          near[q] = own[q] == own[q - 1] && near[q - 1] < near[q] ? near[q - 1] : near[q];
        const __m512d t0 = _mm512_loadu_pd(thr), t1 = _mm512_loadu_pd(thr + 8);
        std::size_t i = i0;
        if (!by_thr) {
          // Eight particles at a time, the key_r2 and own_of operations on each lane (sqrt, division, floor and the
          // compares are correctly rounded, so each lane's key is the scalar one's), without a branch on the
          // empty lists (a third of the particles in a dilute gas, at random).
          const bool shares = eb.step > 0.0;
          const __m512d wh = _mm512_set1_pd(eb.wake_h), ubv = _mm512_set1_pd(static_cast<double>(eb.buckets)),
                        stepv = _mm512_set1_pd(eb.step);
          const __m256i qb1 = _mm256_set1_epi32(static_cast<int>(qb + 1));
          for (; i + 8 <= i1; i += 8) {
            const __m256i o0 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(off + i));
            const __m256i o1 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(off + i + 1));
            const __mmask8 full = _mm256_cmpneq_epu32_mask(o0, o1);
            // the least r2 of a non-empty list is at its last entry (the running minimum above)
            const __m256i at = _mm256_sub_epi32(o1, qb1);
            const __m512d r2 = _mm512_mask_i32gather_pd(one, full, at, near, 8);
            __m512d own = one;
            if (shares) {
              __m512d s2 = zero;
              for (int k = 0; k < D; ++k) {
                const __m512d st = _mm512_mul_pd(_mm512_loadu_pd(V[k] + i), dtv);
                s2 = _mm512_add_pd(s2, _mm512_mul_pd(st, st));
              }
              const __m512d r = _mm512_div_pd(_mm512_maskz_sqrt_pd(0xFF, s2), stepv);
              own = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(r, one, _CMP_LT_OQ), one, r);
            }
            const __m512d g = _mm512_sub_pd(
                _mm512_div_pd(_mm512_sub_pd(_mm512_maskz_sqrt_pd(0xFF, r2), trv), _mm512_add_pd(one, own)), mgv);
            const __m512d fl = _mm512_maskz_roundscale_pd(0xFF, _mm512_div_pd(g, wh), _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC);
            __m512d kd = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(fl, ubv, _CMP_LT_OQ), ubv, fl);
            kd = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(g, wh, _CMP_LT_OQ), kd, zero);
            kd = _mm512_mask_blend_pd(full, ubv, kd);  // an empty list: buckets
            _mm_storeu_si128(reinterpret_cast<__m128i*>(wake_key + i), _mm256_cvtepi32_epi16(_mm512_maskz_cvttpd_epi32(0xFF, kd)));
          }
        }
        for (; i < i1; ++i) {
          const bool empty = off[i + 1] == off[i];
          const double r2 = near[(empty ? off[i] + 1 : off[i + 1]) - qb - 1];
          std::uint16_t k;
          if (by_thr) {
            const __m512d rv = _mm512_set1_pd(r2);
            k = static_cast<std::uint16_t>(__builtin_popcount(_mm512_cmp_pd_mask(t0, rv, _CMP_LE_OQ)) +
                                           __builtin_popcount(_mm512_cmp_pd_mask(t1, rv, _CMP_LE_OQ)));
          } else {
            k = empty ? std::uint16_t{0} : key_r2(r2, own_of(i));
          }
          wake_key[i] = empty ? static_cast<std::uint16_t>(eb.buckets) : k;
        }
        i0 = i1;
      }
    }
#endif
    for (std::size_t i = i0; i < hi; ++i) {  // (all of them without AVX-512)
      if (off[i + 1] == off[i]) {
        if (keys) wake_key[i] = static_cast<std::uint16_t>(eb.buckets);
        if (least) least_flight[i] = 65535;
        continue;
      }
      double g2 = INFINITY;  // the least r2 (wake_gap is monotone in it: its least value is at g2)
      std::uint16_t fmin = 65535;
      for (std::uint32_t q = off[i]; q < off[i + 1]; ++q) {
        const std::uint32_t j = idx[q];
        double r0[3] = {0, 0, 0}, r2 = 0;
        for (int k = 0; k < D; ++k) {
          r0[k] = min_image(p.x[k][i] - p.x[k][j], L, hL);
          r2 += r0[k] * r0[k];
        }
        g2 = r2 < g2 ? r2 : g2;
        if (!bounds) continue;
        gap[q] = gap_bound_of(r2, eb.two_r, eb.margin);
        if (!flight) continue;
        if (j >= n) {
          fl[q] = 0;
          fmin = 0;
          continue;
        }
        double w[3] = {0, 0, 0};
        for (int k = 0; k < D; ++k) w[k] = p.v[k][i] * eb.dt - p.v[k][j] * eb.dt;
        fl[q] = D == 3 ? free_flight_steps<3>(r0, w, eb.rho2) : free_flight_steps<2>(r0, w, eb.rho2);
        fmin = fl[q] < fmin ? fl[q] : fmin;
      }
      if (keys) wake_key[i] = key_r2(g2, own_of(i));
      if (least) least_flight[i] = fmin;
    }
  });
}

void pair_wake_keys(const Particles& p, double L, const NeighborLists& nl, const EntryBounds& eb,
                    std::uint16_t* wake_key, std::vector<std::uint32_t>* scratch) {
  const std::size_t n = p.nlocal;
  if (!(eb.step > 0.0) || eb.buckets < 1 || n == 0) return;
  const int D = p.dim;
  const double hL = 0.5 * L, h = eb.wake_h, inv_h = 1.0 / h, u = eb.step, lost = eb.two_r + 2.0 * eb.margin;
  const std::uint16_t K = static_cast<std::uint16_t>(eb.buckets);
  const std::uint32_t* off = nl.offset.data();
  const std::uint32_t* idx = nl.index.data();
  const double* V[3] = {p.v[0].data(), p.v[1].data(), D == 3 ? p.v[2].data() : nullptr};
  const double* X[3] = {p.x[0].data(), p.x[1].data(), D == 3 ? p.x[2].data() : nullptr};
  // The live particles (a list, and a key below buckets: only theirs can rise) and their entries, numbered
  // consecutively: live[w] is the particle, its entries are [first[w], first[w + 1]), at[e] the live number
  // of entry e's owner. Per live entry, rounded down to floats (a smaller bound is still a bound): the
  // both-asleep bound D / (own_i + own_j) and the coefficients of the bound once j is awake, D / (1 + own_i)
  // + (1 - own_j) / (1 + own_i) W_j (a ghost: own_j = 1, slope 0). The margin in D covers the rounding in
  // doubles.
  std::size_t m = 0, E = 0;
  for (std::size_t i = 0; i < n; ++i) {  // (no branch: a quarter of the particles are live, at random)
    const std::size_t on = (off[i + 1] > off[i]) & (wake_key[i] < K);
    m += on;
    E += (off[i + 1] - off[i]) & (0 - on);
  }
  if (m == 0) return;
  std::vector<std::uint32_t> own_scratch;
  std::vector<std::uint32_t>& sc = scratch ? *scratch : own_scratch;
  sc.resize(std::max(sc.size(), 2 * m + 2 + 2 * E));
  std::uint32_t* const live = sc.data();
  std::uint32_t* const first = live + m;
  std::uint32_t* const at = first + m + 1;  // (E + 1: list_owners writes one past the last entry)
  std::uint32_t* const nbr = at + E + 1;
  {
    std::size_t w = 0, i = 0;
#if defined(__AVX512F__) && defined(__AVX512VL__) && defined(__AVX512BW__)
    const __m512i iota = _mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0);
    const __m256i Kv = _mm256_set1_epi16(static_cast<short>(K));
    for (; i + 16 <= n; i += 16) {
      const __m512i o0 = _mm512_loadu_si512(off + i), o1 = _mm512_loadu_si512(off + i + 1);
      const __m256i k = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(wake_key + i));
      const __mmask16 on = _mm512_cmpgt_epu32_mask(o1, o0) & _mm256_cmplt_epu16_mask(k, Kv);
      _mm512_mask_compressstoreu_epi32(live + w, on,
                                       _mm512_add_epi32(iota, _mm512_set1_epi32(static_cast<int>(i))));
      w += static_cast<std::size_t>(__builtin_popcount(on));
    }
#endif
    for (; i < n; ++i)
      if (off[i + 1] > off[i] && wake_key[i] < K) live[w++] = static_cast<std::uint32_t>(i);
  }
  first[0] = 0;
  for (std::size_t w = 0; w < m; ++w) first[w + 1] = first[w] + (off[live[w] + 1] - off[live[w]]);
  // each entry's owner (list_owners over the live lists), then its neighbour: no loop per list
  list_owners(first, 0, m, at);
  for (std::size_t e = 0; e < E; ++e) {
    const std::uint32_t w = at[e];
    nbr[e] = idx[off[live[w]] + static_cast<std::uint32_t>(e - first[w])];
  }
  std::vector<float> both(E), base(E), slope(E);
  auto down = [](double x) {  // x rounded down to a float
    float f = static_cast<float>(x);
    return static_cast<double>(f) > x ? std::nextafter(f, -INFINITY) : f;
  };
  auto coefficients = [&](std::size_t qb, std::size_t qe) {
    std::size_t q0 = qb;
#if defined(__AVX512F__) && defined(__AVX512VL__)
    {
      const __m512d Lv = _mm512_set1_pd(L), hv = _mm512_set1_pd(hL), nhv = _mm512_set1_pd(-hL),
                    zero = _mm512_setzero_pd(), one = _mm512_set1_pd(1.0), dtv = _mm512_set1_pd(eb.dt),
                    uv = _mm512_set1_pd(u), lostv = _mm512_set1_pd(lost);
      const __m256i nv = _mm256_set1_epi32(static_cast<int>(n));
      auto own_of = [&](__m256i pi, __mmask8 lanes) {  // own_share on each lane (1 where not lanes)
        __m512d s2 = zero;
        for (int k = 0; k < D; ++k) {
          const __m512d st = _mm512_mul_pd(_mm512_mask_i32gather_pd(zero, lanes, pi, V[k], 8), dtv);
          s2 = _mm512_add_pd(s2, _mm512_mul_pd(st, st));
        }
        const __m512d r = _mm512_div_pd(_mm512_maskz_sqrt_pd(0xFF, s2), uv);
        return _mm512_mask_blend_pd(_mm512_cmp_pd_mask(r, one, _CMP_LT_OQ) & lanes, one, r);
      };
      auto store_down = [](float* dst, __m512d x) {
        _mm256_storeu_ps(dst,
                         _mm512_maskz_cvt_roundpd_ps(0xFF, x, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC));
      };
      for (; q0 + 8 <= qe; q0 += 8) {
        const __m256i wv = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(at + q0));
        const __m256i iv = _mm256_mmask_i32gather_epi32(_mm256_setzero_si256(), 0xFF, wv, live, 4);
        const __m256i jv = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(nbr + q0));
        const __mmask8 mine = _mm256_cmplt_epu32_mask(jv, nv);
        __m512d r2 = zero;
        for (int k = 0; k < D; ++k) {
          __m512d dk = _mm512_sub_pd(_mm512_mask_i32gather_pd(zero, 0xFF, iv, X[k], 8),
                                     _mm512_mask_i32gather_pd(zero, 0xFF, jv, X[k], 8));
          dk = _mm512_mask_sub_pd(dk, _mm512_cmp_pd_mask(dk, hv, _CMP_GT_OQ), dk, Lv);
          dk = _mm512_mask_add_pd(dk, _mm512_cmp_pd_mask(dk, nhv, _CMP_LT_OQ), dk, Lv);
          r2 = _mm512_add_pd(r2, _mm512_mul_pd(dk, dk));
        }
        const __m512d g = _mm512_sub_pd(_mm512_maskz_sqrt_pd(0xFF, r2), lostv);
        const __m512d oi = own_of(iv, 0xFF), oj = own_of(jv, mine);
        const __m512d inv1 = _mm512_div_pd(one, _mm512_add_pd(one, oi));
        store_down(both.data() + q0, _mm512_div_pd(g, _mm512_add_pd(oi, oj)));
        store_down(base.data() + q0, _mm512_mul_pd(g, inv1));
        store_down(slope.data() + q0, _mm512_mul_pd(_mm512_sub_pd(one, oj), inv1));
      }
    }
#endif
    for (std::size_t q = q0; q < qe; ++q) {
      const std::size_t i = live[at[q]], j = nbr[q];
      double r2 = 0;
      for (int k = 0; k < D; ++k) {
        const double d = min_image(X[k][i] - X[k][j], L, hL);
        r2 += d * d;
      }
      const double g = std::sqrt(r2) - lost;
      const double oi = own_share(V, i, D, eb.dt, u), oj = j < n ? own_share(V, j, D, eb.dt, u) : 1.0;
      const double inv1 = 1.0 / (1.0 + oi);
      both[q] = down(g / (oi + oj));
      base[q] = down(g * inv1);
      slope[q] = down((1.0 - oj) * inv1);
    }
  };
  // (in parts of the live particles, each part's entries a run: every part's output is its own)
  task_ranges(m, [&](std::size_t w0, std::size_t w1) { coefficients(first[w0], first[w1]); });
  // the bucket of bound g: the largest k <= buckets with k h <= g (the engine wakes bucket k once M >= k h),
  // 0 for a NaN; no branch (the bounds fall on either side of h and of buckets h at random)
  const double Kd = static_cast<double>(K);
  auto bucket = [&](double g) -> std::uint16_t {
    double t = g * inv_h;
    t = t > 0.0 ? t : 0.0;
    t = t < Kd ? t : Kd;
    int k = static_cast<int>(t);
    k -= ((k > 0) & (static_cast<double>(k) * h > g)) ? 1 : 0;
    k += ((k < K) & (static_cast<double>(k + 1) * h <= g)) ? 1 : 0;
    return static_cast<std::uint16_t>(k);
  };
  // The greatest keys that hold together: each live key starts at buckets (its neighbours asleep until the
  // lists expire) and falls, pass by pass, to the bucket of its least bound with its neighbours' keys of the
  // pass before (never below its key on entry), until no key changes: then each key holds given the buckets
  // its neighbours wake in. Each pass takes the same values whatever the particles' order (min and max over
  // the same bounds), so the keys do not depend on it. Should the keys still change after kPasses, the ones
  // on entry stay (they hold whatever the neighbours do). Each pass: every live entry's bound, the running
  // least per owner (an owner's least at its last entry), then each live particle's key.
  constexpr int kPasses = 24;
  std::vector<std::uint16_t> entry(m), key(m, K),
      prev(n + 2);  // (+2: the gathers read 32 bits at a 16-bit key)
  std::copy(wake_key, wake_key + n, prev.begin());
  for (std::size_t w = 0; w < m; ++w) {
    entry[w] = wake_key[live[w]];
    prev[live[w]] = K;
  }
  std::vector<float> least(E);  // (rounded down: a smaller bound is still a bound)
  // one pass over the live particles [w0, w1) (their entries a run, so the running least starts afresh at its
  // first): false where a key changed
  auto pass_part = [&](std::size_t w0, std::size_t w1) {
    const std::size_t qb = first[w0], qe = first[w1];
    std::size_t q = qb;
#if defined(__AVX512F__) && defined(__AVX512VL__)
    {
      const __m256i nv = _mm256_set1_epi32(static_cast<int>(n)), low = _mm256_set1_epi32(0xFFFF);
      const __m512d hv = _mm512_set1_pd(h);
      for (; q + 8 <= qe; q += 8) {
        const __m256i jv = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(nbr + q));
        const __mmask8 mine = _mm256_cmplt_epu32_mask(jv, nv);
        const __m256i kj = _mm256_and_si256(
            _mm256_mmask_i32gather_epi32(_mm256_setzero_si256(), mine, jv, prev.data(), 2), low);
        const __m512d W =
            _mm512_mul_pd(_mm512_maskz_cvtepi32_pd(0xFF, kj), hv);  // 0 for a ghost (slope 0 too)
        const __m512d x =
            _mm512_add_pd(_mm512_maskz_cvtps_pd(0xFF, _mm256_loadu_ps(base.data() + q)),
                          _mm512_mul_pd(_mm512_maskz_cvtps_pd(0xFF, _mm256_loadu_ps(slope.data() + q)), W));
        const __m512d G =
            _mm512_maskz_min_pd(0xFF, _mm512_maskz_cvtps_pd(0xFF, _mm256_loadu_ps(both.data() + q)), x);
        _mm256_storeu_ps(least.data() + q,
                         _mm512_maskz_cvt_roundpd_ps(0xFF, G, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC));
      }
    }
#endif
    for (; q < qe; ++q) {  // (min_pd's order: the second operand for a NaN)
      const std::uint32_t j = nbr[q];
      const double W = j < n ? static_cast<double>(prev[j]) * h : 0.0;
      const double x = static_cast<double>(base[q]) + static_cast<double>(slope[q]) * W, a = both[q];
      least[q] = down(a < x ? a : x);
    }
    float run = qe > qb ? least[qb] : 0.0f;  // (in a register: no store-to-load chain through least)
    for (std::size_t e = qb + 1; e < qe; ++e) {
      const float lo = std::min(run, least[e]);
      run = at[e] == at[e - 1] ? lo : least[e];
      least[e] = run;
    }
    bool same = true;
    std::size_t w = w0;
#if defined(__AVX512F__) && defined(__AVX512VL__) && defined(__AVX512BW__)
    {
      // eight live particles at a time, bucket's operations on each lane
      const __m512d hv = _mm512_set1_pd(h), ihv = _mm512_set1_pd(inv_h), zero = _mm512_setzero_pd(),
                    Kv = _mm512_set1_pd(Kd);
      const __m256i one = _mm256_set1_epi32(1), Ki = _mm256_set1_epi32(K);
      __mmask8 moved = 0;
      for (; w + 8 <= w1; w += 8) {
        const __m256i lastv =
            _mm256_sub_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(first + w + 1)), one);
        const __m512d g = _mm512_maskz_cvtps_pd(
            0xFF, _mm256_mmask_i32gather_ps(_mm256_setzero_ps(), 0xFF, lastv, least.data(), 4));
        __m512d t = _mm512_mul_pd(g, ihv);
        t = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(t, zero, _CMP_GT_OQ), zero, t);  // (a NaN: 0)
        t = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(t, Kv, _CMP_LT_OQ), Kv, t);
        __m256i k = _mm512_maskz_cvttpd_epi32(0xFF, t);
        const __mmask8 over =
            _mm256_cmpgt_epi32_mask(k, _mm256_setzero_si256()) &
            _mm512_cmp_pd_mask(_mm512_mul_pd(_mm512_maskz_cvtepi32_pd(0xFF, k), hv), g, _CMP_GT_OQ);
        k = _mm256_mask_sub_epi32(k, over, k, one);
        const __m512d k1 = _mm512_maskz_cvtepi32_pd(0xFF, _mm256_add_epi32(k, one));
        const __mmask8 under =
            _mm256_cmplt_epi32_mask(k, Ki) & _mm512_cmp_pd_mask(_mm512_mul_pd(k1, hv), g, _CMP_LE_OQ);
        k = _mm256_mask_add_epi32(k, under, k, one);
        const __m256i ek =
            _mm256_cvtepu16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(entry.data() + w)));
        const __m256i pk =
            _mm256_cvtepu16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(key.data() + w)));
        k = _mm256_max_epu32(k, ek);
        moved |= _mm256_cmpneq_epu32_mask(k, pk);
        _mm_storeu_si128(reinterpret_cast<__m128i*>(key.data() + w), _mm256_cvtepi32_epi16(k));
      }
      same = moved == 0;
    }
#endif
    for (; w < w1; ++w) {
      const std::uint16_t k = std::max(bucket(least[first[w + 1] - 1]), entry[w]);
      same = same && k == key[w];
      key[w] = k;
    }
    return same;
  };
  bool settled = false;
  for (int pass = 0; pass < kPasses && !settled; ++pass) {
    std::atomic<bool> all_same{true};
    task_ranges(m, [&](std::size_t w0, std::size_t w1) {
      if (!pass_part(w0, w1)) all_same.store(false, std::memory_order_relaxed);
    });
    settled = all_same.load();
    task_ranges(m, [&](std::size_t w0, std::size_t w1) {
      for (std::size_t c = w0; c < w1; ++c) prev[live[c]] = key[c];
    });
  }
  for (std::size_t c = 0; c < m; ++c) wake_key[live[c]] = settled ? key[c] : entry[c];
}

void partition_by_key(Particles& p, NeighborLists& nl, std::size_t b, std::size_t e, const std::uint16_t* key,
                      int nkeys, std::size_t* starts, std::vector<std::uint32_t>& order,
                      std::vector<double>& scratch, bool accel_live) {
  const std::size_t n = p.nlocal, m = e - b;
  // the per-entry bounds describe the old order: dropped (the engine makes them after the partition)
  std::vector<float>().swap(nl.gap);
  std::vector<std::uint16_t>().swap(nl.flight);
  // A stable counting sort in parts: [b, e) in C chunks (fixed, so the two passes below agree whichever thread runs
  // which chunk), counted per chunk; chunk c's particles of key k land after those of the earlier chunks. A count
  // per (chunk, key): as many chunks as threads, not more.
  const std::size_t C = static_cast<std::size_t>(std::min(loop_parts(m), loop_threads()));
  const std::size_t K = static_cast<std::size_t>(nkeys);
  std::vector<std::size_t> pos(C * K, 0);  // counts per (chunk, key), then where each chunk's group begins
  const int Ci = static_cast<int>(C);
  auto chunk = [&](std::size_t c) {
    const int ci = static_cast<int>(c);
    return std::pair{b + part_cut(m, ci, Ci), b + part_cut(m, ci + 1, Ci)};
  };
  std::vector<char> unsorted(C, 0);  // per chunk: a key below its predecessor's
  task_loop(Ci, [&](int ci) {
    const std::size_t c = static_cast<std::size_t>(ci);
    const auto [lo, hi] = chunk(c);
    std::size_t* cnt = pos.data() + c * K;
    bool down = false;  // (a local: the chunks' flags share a cache line)
    for (std::size_t i = lo; i < hi; ++i) {
      ++cnt[key[i]];
      down = down || (i > b && key[i - 1] > key[i]);
    }
    unsorted[c] = down ? 1 : 0;
  });
  const bool sorted = std::find(unsorted.begin(), unsorted.end(), 1) == unsorted.end();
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
  // [0, n) in its own parts (no count per key here: as many as loop_parts gives)
  const int Cn = loop_parts(n);
  std::vector<std::uint32_t> part(static_cast<std::size_t>(Cn) + 1, 0);  // entries per part, then its first offset
  auto nchunk = [&](std::size_t c) {
    const int ci = static_cast<int>(c);
    return std::pair{part_cut(n, ci, Cn), part_cut(n, ci + 1, Cn)};
  };
  task_loop(Ci, [&](int ci) {
    const auto [lo, hi] = chunk(static_cast<std::size_t>(ci));
    std::size_t* fill = pos.data() + static_cast<std::size_t>(ci) * K;
    for (std::size_t i = lo; i < hi; ++i) ord[fill[key[i]]++] = static_cast<std::uint32_t>(i);
  });
  task_ranges(m, [&](std::size_t q0, std::size_t q1) {
    for (std::size_t q = q0; q < q1; ++q) where[ord[q] - b] = static_cast<std::uint32_t>(b + q);
  });
  if (Cn > 1) {  // (one part needs no part sums: part[0] = 0 is its start)
    task_loop(Cn, [&](int ci) {
      const auto [lo, hi] = nchunk(static_cast<std::size_t>(ci));
      std::uint32_t sum = 0;
      for (std::size_t i = lo; i < hi; ++i) {
        const std::size_t old = old_of(i);
        sum += off[old + 1] - off[old];
      }
      part[static_cast<std::size_t>(ci) + 1] = sum;
    });
    for (std::size_t c = 0; c < static_cast<std::size_t>(Cn); ++c) part[c + 1] += part[c];
  }
  task_loop(Cn, [&](int ci) {
    const auto [lo, hi] = nchunk(static_cast<std::size_t>(ci));
    std::uint32_t at = part[static_cast<std::size_t>(ci)];
    for (std::size_t i = lo; i < hi; ++i) {
      const std::size_t old = old_of(i);
      at += off[old + 1] - off[old];
      o2[i + 1] = at;
    }
  });
  // The entries, renumbered into a second array; the old one is freed at once (the index exists twice only here).
  {
    const std::uint32_t* idx = nl.index.data();
    std::vector<std::uint32_t>& i2 = nl.index_scratch;
    i2.resize(nl.index.size());
    // Entry by entry in the old order, each one's owner from list_owners, in blocks of about kBlock entries; each part
    // takes the entries of a range of old particles, so the parts write disjoint entries.
    constexpr std::uint32_t kBlock = 1024;
    const std::uint32_t mb = static_cast<std::uint32_t>(m);
    auto new_of = [&](std::uint32_t old) {  // old index -> new index (where, inside [b, e))
      const std::uint32_t r = old - static_cast<std::uint32_t>(b);
      const std::uint32_t w = where[r < mb ? r : 0];
      return r < mb ? w : old;
    };
    task_loop(Cn, [&](int ci) {
      const auto [lo, hi] = nchunk(static_cast<std::size_t>(ci));
      std::vector<std::uint32_t> own(kBlock + 1);
      std::uint32_t* i2d = i2.data();
      for (std::size_t i0 = lo; i0 < hi;) {
        // the block: old particles [i0, i1), their entries from qb on
        const std::size_t i1 = list_block_end(off, i0, hi, kBlock);
        const std::uint32_t qb = off[i0], mq = off[i1] - qb;
        if (own.size() < mq + 1u) own.resize(mq + 1u);
        list_owners(off, i0, i1, own.data());
        for (std::uint32_t q = 0; q < mq; ++q) {
          const std::uint32_t run = own[q], j = idx[qb + q];
          i2d[o2[new_of(run)] + (qb + q - off[run])] = new_of(j);
        }
        i0 = i1;
      }
    });
    nl.index.swap(i2);
    std::vector<std::uint32_t>().swap(i2);
  }
  nl.offset.swap(o2);
  std::vector<std::uint32_t>().swap(o2);
  detail::permute_owned(p, order.data(), b, m, scratch, accel_live);
}

}  // namespace granular
