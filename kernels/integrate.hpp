// Velocity Verlet, with the damping evaluated at the half-step velocity (as LAMMPS's fix nve does with its
// granular pair styles):  v += a dt/2;  x += v dt;  [a = a(x, v)];  v += a dt/2.
// Positions are wrapped into [0, L) at every drift, per particle, so the wrapped coordinate is the same whatever
// the decomposition.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>
#include <vector>
#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "kernels/task_loop.hpp"

namespace granular {

inline double wrap(double x, double L) {
  if (x >= L) x -= L;
  else if (x < 0.0) {
    x += L;
    if (x >= L) x = 0.0;  // -tiny + L rounds to L
  }
  return x;
}

// wrap() without branches, so loops that call it vectorize: the same result for every input. Both candidates are
// computed whatever y is, and only selected between: a subtraction under a condition is control flow the compiler
// may not turn into a select (it would evaluate an operation that may trap), and the loop stays scalar.
inline double wrap_select(double y, double L) {
  const double up = y - L;
  double dn = y + L;
  dn = dn >= L ? 0.0 : dn;
  const double low = y < 0.0 ? dn : y;
  return y >= L ? up : low;
}

// Maps a position in a run of particles to a particle index: the identity (a dense run).
struct Identity {
  std::size_t operator()(std::size_t q) const { return q; }
};

struct DriftStats {
  double step2 = 0;  // largest squared displacement in this step
  bool finite = true;
  // From the largest bit pattern of the squared steps (non-negative doubles order like their bits; inf and NaN lie
  // above every finite value): finite unless it exceeds 1e300, which catches NaN and inf.
  static DriftStats from_bits(std::uint64_t top) {
    DriftStats st;
    std::uint64_t lim;
    const double big = 1e300;
    std::memcpy(&lim, &big, sizeof lim);
    st.finite = top <= lim;
    if (st.finite) std::memcpy(&st.step2, &top, sizeof top);
    return st;
  }
};

// The first of the particles [0, n) with a non-finite coordinate in x[0..d-1], or n if there is none. All finite is
// the common case: a branch-free pass over the exponent bits (an integer OR reduction, which vectorizes), then a
// search only when something was found.
inline std::size_t first_non_finite(const double* const* x, int d, std::size_t n) {
  constexpr std::uint64_t kExp = 0x7ff0000000000000ULL;  // all ones: inf or NaN
  const int P = loop_parts(n);
  std::vector<std::uint64_t> any(static_cast<std::size_t>(P), 0);  // per part
  task_loop(P, [&](int c) {
    std::uint64_t found = 0;
    const std::size_t i0 = part_cut(n, c, P), i1 = part_cut(n, c + 1, P);
    for (int k = 0; k < d; ++k) {
      const double* xk = x[k];
#pragma omp simd reduction(| : found)
      for (std::size_t i = i0; i < i1; ++i) {
        std::uint64_t b;
        std::memcpy(&b, &xk[i], sizeof b);
        found |= static_cast<std::uint64_t>((~b & kExp) == 0);
      }
    }
    any[static_cast<std::size_t>(c)] = found;
  });
  if (std::find(any.begin(), any.end(), 1u) == any.end()) return n;
  for (std::size_t i = 0; i < n; ++i)
    for (int k = 0; k < d; ++k)
      if (!std::isfinite(x[k][i])) return i;
  return n;
}

// Particle i's squared step length sum_k (v_k dt)^2, as the drift computes a step.
inline double step2_of(const double* const* v, std::size_t i, int d, double dt) {
  double s2 = 0;
  for (int k = 0; k < d; ++k) {
    const double st = v[k][i] * dt;
    s2 += st * st;
  }
  return s2;
}

// The largest squared step length over the n particles (step2_of; 0 for n = 0).
inline double max_step2(const double* const* v, int d, std::size_t n, double dt) {
  const int P = loop_parts(n);
  std::vector<double> top(static_cast<std::size_t>(P), 0.0);  // per part
  task_loop(P, [&](int c) {
    double t = 0;
    const std::size_t i0 = part_cut(n, c, P), i1 = part_cut(n, c + 1, P);
    for (std::size_t i = i0; i < i1; ++i) {
      const double s2 = step2_of(v, i, d, dt);
      t = s2 > t ? s2 : t;
    }
    top[static_cast<std::size_t>(c)] = t;
  });
  return *std::max_element(top.begin(), top.end());
}

// First half of the step for particles idx(b) .. idx(e - 1): half kick and drift, and the largest step length (the
// skin check sums its global maximum over the steps since the last rebuild). With Pending, the previous step's second
// half kick is applied first in the same pass: v = (v + h a) + h a is exactly what kick() followed by kick_drift()
// computes, so deferring the second kick to the next step saves a pass over v and a without changing a bit.
// idx maps a position to a particle index (Identity for a dense run, or the engine's list of awake boundary
// particles).
template <int D, bool Pending, class Idx>
inline DriftStats kick_drift_at(double* const* x, double* const* v, const double* const* a, Idx idx, std::size_t b,
                                std::size_t e, double dt, double L) {
  const double h = 0.5 * dt;
  // The largest squared step as an integer max of the bit patterns (non-negative doubles order like their bits, and
  // inf and NaN lie above every finite value): the loop has no branch and vectorizes.
  std::uint64_t top = 0;
  for (std::size_t q = b; q < e; ++q) {
    const std::size_t i = idx(q);
    double s2 = 0.0;
    for (int k = 0; k < D; ++k) {
      double vk = v[k][i];
      if constexpr (Pending) vk += h * a[k][i];
      vk += h * a[k][i];
      v[k][i] = vk;
      const double step = vk * dt;
      s2 += step * step;
      x[k][i] = wrap_select(x[k][i] + step, L);
    }
    std::uint64_t bits;
    std::memcpy(&bits, &s2, sizeof bits);
    top = bits > top ? bits : top;
  }
  return DriftStats::from_bits(top);
}

namespace detail {
// One component of kick_drift over a dense run, restrict-qualified so that it vectorizes.
template <bool Pending>
inline void kick_drift_component(double* __restrict x, double* __restrict v, const double* __restrict a,
                                 double* __restrict s2, std::size_t m, double h, double dt, double L) {
  for (std::size_t j = 0; j < m; ++j) {
    double vk = v[j];
    if constexpr (Pending) vk += h * a[j];
    vk += h * a[j];
    v[j] = vk;
    const double step = vk * dt;
    s2[j] += step * step;
    x[j] = wrap_select(x[j] + step, L);
  }
}
}  // namespace detail

// kick_drift_at for the dense run [b, e): the same arithmetic in the same order (s2 sums the components in order),
// one component at a time over blocks, so the loops vectorize.
template <int D, bool Pending = false>
inline DriftStats kick_drift(double* const* x, double* const* v, const double* const* a, std::size_t b, std::size_t e,
                             double dt, double L) {
  constexpr std::size_t B = 256;
  const double h = 0.5 * dt;
  double s2[B];
  std::uint64_t top = 0;
  for (std::size_t q0 = b; q0 < e; q0 += B) {
    const std::size_t m = e - q0 < B ? e - q0 : B;
    for (std::size_t j = 0; j < m; ++j) s2[j] = 0.0;
    for (int k = 0; k < D; ++k) detail::kick_drift_component<Pending>(x[k] + q0, v[k] + q0, a[k] + q0, s2, m, h, dt, L);
    for (std::size_t j = 0; j < m; ++j) {
      std::uint64_t bits;
      std::memcpy(&bits, &s2[j], sizeof bits);
      top = bits > top ? bits : top;
    }
  }
  return DriftStats::from_bits(top);
}

// Second half kick for particles idx(b) .. idx(e - 1).
template <int D, class Idx = Identity>
inline void kick(double* const* v, const double* const* a, std::size_t b, std::size_t e, double dt, Idx idx = {}) {
  const double h = 0.5 * dt;
  for (std::size_t q = b; q < e; ++q) {
    const std::size_t i = idx(q);
    for (int k = 0; k < D; ++k) v[k][i] += h * a[k][i];
  }
}

// A particle that cannot touch anything before the next rebuild (or before the engine wakes it) feels no force, so
// each step's kick leaves v as it is and its drift is x = wrap(x + v dt): `steps` such drifts of the particles
// idx(b) .. idx(e - 1), done at once when somebody needs the positions. This is the arithmetic kick_drift does for
// a = 0, bit for bit (v must not be -0.0, which the engine rules out by adding 0.0 when the particle goes idle), so
// when the drifts are done does not change a bit.
//
// Most coordinates take a closed form of the chain x_{k+1} = x_k + s (idle_closed_form); the others run the chain
// step by step, W at a time so that the steps of one (a dependency chain) overlap with those of the others (SIMD
// lanes).
namespace detail {
// The chain's end after steps >= 3 steps from x0 (no wrap) when it can be had without the steps: x1, x2, x3 by the
// steps themselves and, if x1 .. x3 and the end lie strictly inside one binade [lo, 2 lo) and inside [0, L), the end
// x2 + (steps - 2)(x3 - x2). Inside a binade the doubles are the multiples of one ulp u, so x + s rounds to x plus
// the multiple of u nearest to s: the same increment at every step, except for a tie (s half-way between two
// multiples), where rounding to even gives the same increment from an even x on, and x2, the result of such a
// rounding inside the binade, is even. (steps - 2)(x3 - x2) is an integer multiple of u below 2^52 u, so the
// product and the sum are exact, and an end that left the binade shows as outside it. ok = false: not taken.
inline double idle_closed_form(double x0, double s, double steps_m2, double L, bool& ok) {
  const double x1 = x0 + s, x2 = x1 + s, x3 = x2 + s, d = x3 - x2;
  std::uint64_t bits;
  std::memcpy(&bits, &x2, sizeof bits);
  bits &= 0xfff0000000000000ull;  // x2 with its significand cleared: the binade's lower end (x2 > 0)
  double lo;
  std::memcpy(&lo, &bits, sizeof lo);
  const double hi = 2.0 * lo, f = x2 + steps_m2 * d;
  const double lo1 = x1 < x3 ? x1 : x3, lo2 = lo1 < f ? lo1 : f, hi1 = x1 > x3 ? x1 : x3, hi2 = hi1 > f ? hi1 : f;
  ok = x2 > 0.0 && lo2 > lo && hi2 < hi && hi2 < L && std::fabs(d) * steps_m2 < lo;
  return f;
}
#if defined(__AVX512F__)
// idle_closed_form on eight lanes: the same operations, so the same bits; returns the lanes it takes.
inline __mmask8 idle_closed_form8(__m512d x0, __m512d s, double steps_m2, double L, __m512d& f) {
  const __m512d m2 = _mm512_set1_pd(steps_m2);
  const __m512d x1 = _mm512_add_pd(x0, s), x2 = _mm512_add_pd(x1, s), x3 = _mm512_add_pd(x2, s),
                d = _mm512_sub_pd(x3, x2);
  const __m512d lo = _mm512_castsi512_pd(
      _mm512_and_si512(_mm512_castpd_si512(x2), _mm512_set1_epi64(static_cast<long long>(0xfff0000000000000ull))));
  const __m512d hi = _mm512_mul_pd(_mm512_set1_pd(2.0), lo);
  f = _mm512_add_pd(x2, _mm512_mul_pd(m2, d));
  // (the maskz forms: GCC 12's plain min and max read an undefined operand)
  const __m512d lo2 = _mm512_maskz_min_pd(0xFF, _mm512_maskz_min_pd(0xFF, x1, x3), f),
                hi2 = _mm512_maskz_max_pd(0xFF, _mm512_maskz_max_pd(0xFF, x1, x3), f);
  const __m512d ad = _mm512_castsi512_pd(
      _mm512_and_si512(_mm512_castpd_si512(d), _mm512_set1_epi64(0x7fffffffffffffffll)));
  return _mm512_cmp_pd_mask(x2, _mm512_setzero_pd(), _CMP_GT_OQ) & _mm512_cmp_pd_mask(lo2, lo, _CMP_GT_OQ) &
         _mm512_cmp_pd_mask(hi2, hi, _CMP_LT_OQ) & _mm512_cmp_pd_mask(hi2, _mm512_set1_pd(L), _CMP_LT_OQ) &
         _mm512_cmp_pd_mask(_mm512_mul_pd(ad, m2), lo, _CMP_LT_OQ);
}
#endif
}  // namespace detail

template <int D, class Idx>
inline void drift_idle(double* const* x, const double* const* v, Idx idx, std::size_t b, std::size_t e,
                       std::int64_t steps, double dt, double L) {
  constexpr std::size_t B = 32, W = D * B;  // W independent chains: enough to hide the add latency
  if (steps <= 0) return;
  // the chains, W at a time: xs[j] from x0[j] by s[j], written to x[kd[j]][at[j]]
  double x0[W], s[W], xs[W];
  std::size_t at[W];
  int kd[W];
  std::size_t np = 0;
  auto chains = [&] {
    for (std::size_t j = np; j < W; ++j) x0[j] = 0.0, s[j] = 0.0;
    // The chain without the wrap: with a fixed step the sum is monotone, so if it ends inside [0, L) no step
    // left the box and no wrap would have fired: these are the wrapped chain's bits. The few coordinates that
    // crossed the boundary are redone with the wrap at every step.
    for (std::size_t j = 0; j < W; ++j) xs[j] = x0[j];
    for (std::int64_t n = 0; n < steps; ++n)
      for (std::size_t j = 0; j < W; ++j) xs[j] += s[j];
    for (std::size_t j = 0; j < np; ++j) {
      if (!(xs[j] >= 0.0 && xs[j] < L)) {
        double y = x0[j];
        for (std::int64_t n = 0; n < steps; ++n) y = wrap(y + s[j], L);
        xs[j] = y;
      }
      x[kd[j]][at[j]] = xs[j];
    }
    np = 0;
  };
  if (steps < 8) {  // (shorter chains cost less than the closed form)
    for (std::size_t q = b; q < e; ++q) {
      const std::size_t i = idx(q);
      for (int k = 0; k < D; ++k) {
        x0[np] = x[k][i], s[np] = v[k][i] * dt, at[np] = i, kd[np] = k;
        if (++np == W) chains();
      }
    }
  } else {
    const double m2 = static_cast<double>(steps - 2);
#if defined(__AVX512F__)
    // the closed form eight particles at a time (their coordinates loaded whole for a dense run, else gathered),
    // each coordinate it cannot take queued for the chains
    const __m512d dtv = _mm512_set1_pd(dt);
    for (std::size_t q0 = b; q0 < e; q0 += 8) {
      const std::size_t cnt = e - q0 < 8 ? e - q0 : 8;
      const __mmask8 lanes = static_cast<__mmask8>((1u << cnt) - 1u);
      __m512i iv = _mm512_setzero_si512();
      if constexpr (!std::is_same_v<Idx, Identity>) {
        alignas(64) long long ix[8] = {0, 0, 0, 0, 0, 0, 0, 0};
        for (std::size_t l = 0; l < cnt; ++l) ix[l] = static_cast<long long>(idx(q0 + l));
        iv = _mm512_load_si512(ix);
      }
      for (int k = 0; k < D; ++k) {
        __m512d xv, vv;
        if constexpr (std::is_same_v<Idx, Identity>) {
          xv = _mm512_maskz_loadu_pd(lanes, x[k] + q0);
          vv = _mm512_maskz_loadu_pd(lanes, v[k] + q0);
        } else {
          xv = _mm512_mask_i64gather_pd(_mm512_setzero_pd(), lanes, iv, x[k], 8);
          vv = _mm512_mask_i64gather_pd(_mm512_setzero_pd(), lanes, iv, v[k], 8);
        }
        const __m512d sv = _mm512_mul_pd(vv, dtv);
        __m512d fv;
        const __mmask8 good = detail::idle_closed_form8(xv, sv, m2, L, fv) & lanes;
        if constexpr (std::is_same_v<Idx, Identity>) _mm512_mask_storeu_pd(x[k] + q0, good, fv);
        else _mm512_mask_i64scatter_pd(x[k], good, iv, fv, 8);
        if (good == lanes) continue;
        alignas(64) double xs0[8], ss[8];
        _mm512_store_pd(xs0, xv);
        _mm512_store_pd(ss, sv);
        for (std::size_t l = 0; l < cnt; ++l) {
          if ((good >> l) & 1) continue;
          x0[np] = xs0[l], s[np] = ss[l], at[np] = idx(q0 + l), kd[np] = k;
          if (++np == W) chains();
        }
      }
    }
#else
    for (std::size_t q = b; q < e; ++q) {
      const std::size_t i = idx(q);
      for (int k = 0; k < D; ++k) {
        bool ok;
        const double sk = v[k][i] * dt, f = detail::idle_closed_form(x[k][i], sk, m2, L, ok);
        if (ok) {
          x[k][i] = f;
          continue;
        }
        x0[np] = x[k][i], s[np] = sk, at[np] = i, kd[np] = k;
        if (++np == W) chains();
      }
    }
#endif
  }
  if (np > 0) chains();
}

}  // namespace granular
