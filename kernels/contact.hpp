// The contact law, written once (HOOMD's evaluator idea): the force kernel, the restitution calibration and the
// tests all call contact_accel, so the physics is never written twice.
//
// Model (docs/PHYSICS.md): for overlap xi = 2R - |r_ij| > 0, with n = (x_i - x_j)/|x_i - x_j| and dv = v_i - v_j,
//   a_i = s * [ Y xi n - gamma (dv.n) n - gamma_s (dv - (dv.n) n) ]          (acceleration = force / m)
// with s = 1/2 in the `paper` convention (relative motion xi'' + gamma xi' + Y xi = 0) and s = 1 in the `literal`
// one (each particle feels Y m xi and gamma m v_n). The mass cancels from the accelerations.
// No clamp by default: the dashpot may make the normal force attractive just before separation, which is what the
// exact restitution formulas assume. Swapping i and j negates dx and dv, hence n, and leaves xi and dv.n unchanged,
// so a_j = -a_i bit for bit.
#pragma once
#include <cmath>
#include <type_traits>

namespace granular {

// What a scene switches on, as compile-time flags of the kernel (no per-pair branch on scene flags).
enum ContactFlags : unsigned { kNormalDamping = 1u, kTangentialDamping = 2u, kClamp = 4u, kTrapezoidal = 8u };

struct ContactLaw {
  double two_r = 2.0;     // contact distance 2R
  double two_r_sq = 4.0;  // (2R)^2
  double k = 0.5e5;       // s * Y
  double g_n = 51.0;      // s * gamma
  double g_t = 25.5;      // s * gamma_s
  unsigned flags() const {
    const bool damped = g_n != 0.0 || g_t != 0.0;
    return (g_n != 0.0 ? kNormalDamping : 0u) | (g_t != 0.0 ? kTangentialDamping : 0u) | (clamp ? kClamp : 0u) |
           (trapezoidal && damped ? kTrapezoidal : 0u);
  }
  bool clamp = false;
  // Trapezoidal damping: each half kick's dashpot acts on the velocity at its own end of the step (the first half
  // kick of the next step reuses this acceleration, so the step n -> n+1 sees the dashpot at v_n and at v_n+1: the
  // trapezoidal rule). With u the half-step relative velocity, the end-of-step one w = u + dt a_i (a_rel = 2 a_i
  // for the pair, half kick dt/2) is solved in closed form for the pair alone:
  //   normal:     w_n = (u_n + dt k xi) / (1 + dt g_n)
  //   tangential: w_t = u_t / (1 + dt g_t)
  // a pure function of the pair, antisymmetric under i <-> j, so owner-computes and bitwise determinism are kept.
  bool trapezoidal = false;
  double dt_k = 0, inv_an = 1, inv_at = 1;  // dt k, 1 / (1 + dt g_n), 1 / (1 + dt g_t)
  void set_trapezoidal(double dt) {
    trapezoidal = true;
    dt_k = dt * k;
    inv_an = 1.0 / (1.0 + dt * g_n);
    inv_at = 1.0 / (1.0 + dt * g_t);
  }
};

// Adds the acceleration of i due to j to acc[0..D) and returns the overlap xi (> 0), or returns 0 and adds
// nothing when the pair does not touch. dx = x_i - x_j (minimum image), dv = v_i - v_j.
template <int D, unsigned F>
inline double contact_accel(const ContactLaw& c, const double* dx, const double* dv, double* acc) {
  double r2 = 0.0;
  for (int k = 0; k < D; ++k) r2 += dx[k] * dx[k];
  if (!(r2 < c.two_r_sq)) return 0.0;
  const double r = std::sqrt(r2);
  const double inv = 1.0 / r;
  double n[D];
  for (int k = 0; k < D; ++k) n[k] = dx[k] * inv;
  const double xi = c.two_r - r;
  double fn = c.k * xi;
  double vn = 0.0;
  if constexpr ((F & (kNormalDamping | kTangentialDamping)) != 0) {
    for (int k = 0; k < D; ++k) vn += dv[k] * n[k];
  }
  if constexpr ((F & kNormalDamping) != 0) {
    if constexpr ((F & kTrapezoidal) != 0) fn -= c.g_n * ((vn + c.dt_k * xi) * c.inv_an);
    else fn -= c.g_n * vn;
  }
  if constexpr ((F & kClamp) != 0) fn = fn > 0.0 ? fn : 0.0;
  for (int k = 0; k < D; ++k) {
    double ak = fn * n[k];
    if constexpr ((F & kTangentialDamping) != 0) {
      if constexpr ((F & kTrapezoidal) != 0) ak -= c.g_t * ((dv[k] - vn * n[k]) * c.inv_at);
      else ak -= c.g_t * (dv[k] - vn * n[k]);
    }
    acc[k] += ak;
  }
  return xi;
}

// Calls f(std::integral_constant<unsigned, F>{}) for the run-time flags: the one place that turns a scene's
// switches into a compile-time kernel specialisation.
template <class Fn>
inline void with_contact_flags(unsigned flags, Fn&& f) {
  switch (flags) {
#define GRANULAR_FLAG_CASE(v) \
  case v: f(std::integral_constant<unsigned, v>{}); return;
    GRANULAR_FLAG_CASE(0) GRANULAR_FLAG_CASE(1) GRANULAR_FLAG_CASE(2) GRANULAR_FLAG_CASE(3) GRANULAR_FLAG_CASE(4)
    GRANULAR_FLAG_CASE(5) GRANULAR_FLAG_CASE(6) GRANULAR_FLAG_CASE(7) GRANULAR_FLAG_CASE(9) GRANULAR_FLAG_CASE(10)
    GRANULAR_FLAG_CASE(11) GRANULAR_FLAG_CASE(13) GRANULAR_FLAG_CASE(14) GRANULAR_FLAG_CASE(15)
#undef GRANULAR_FLAG_CASE
    default: f(std::integral_constant<unsigned, 15>{}); return;  // unreachable: trapezoidal implies damping
  }
}

// Minimum image of a coordinate difference in a periodic box of side L (|d| < L on input, since both
// coordinates lie in [0, L)). Depends only on the two coordinates, so every rank computes the same bits.
inline double min_image(double d, double L, double half_L) {
  if (d > half_L) return d - L;
  if (d < -half_L) return d + L;
  return d;
}

}  // namespace granular
