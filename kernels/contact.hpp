// The contact law, written once (HOOMD's evaluator idea): the force kernel, the restitution calibration and the
// tests all call contact_accel, so the physics is never written twice.
//
// Model (PHYSICS.md): for overlap xi = 2R - |r_ij| > 0, with n = (x_i - x_j)/|x_i - x_j| and dv = v_i - v_j,
//   a_i = s * [ Y xi n - gamma (dv.n) n - gamma_s (dv - (dv.n) n) ]          (acceleration = force / m)
// with s = 1/2 in the `paper` convention (relative motion xi'' + gamma xi' + Y xi = 0) and s = 1 in the `literal`
// one (each particle feels Y m xi and gamma m v_n). The mass cancels from the accelerations.
// No clamp by default: the dashpot may make the normal force attractive just before separation, which is what the
// exact restitution formulas assume. Swapping i and j negates dx and dv, hence n, and leaves xi and dv.n unchanged,
// so a_j = -a_i bit for bit.
#pragma once
#include <cmath>

namespace granular {

// What a scene switches on, as compile-time flags of the kernel (no per-pair branch on scene flags).
enum ContactFlags : unsigned { kNormalDamping = 1u, kTangentialDamping = 2u, kClamp = 4u };

struct ContactLaw {
  double two_r = 2.0;     // contact distance 2R
  double two_r_sq = 4.0;  // (2R)^2
  double k = 0.5e5;       // s * Y
  double g_n = 51.0;      // s * gamma
  double g_t = 25.5;      // s * gamma_s
  unsigned flags() const {
    return (g_n != 0.0 ? kNormalDamping : 0u) | (g_t != 0.0 ? kTangentialDamping : 0u) | (clamp ? kClamp : 0u);
  }
  bool clamp = false;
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
  if constexpr ((F & kNormalDamping) != 0) fn -= c.g_n * vn;
  if constexpr ((F & kClamp) != 0) fn = fn > 0.0 ? fn : 0.0;
  for (int k = 0; k < D; ++k) {
    double ak = fn * n[k];
    if constexpr ((F & kTangentialDamping) != 0) ak -= c.g_t * (dv[k] - vn * n[k]);
    acc[k] += ak;
  }
  return xi;
}

// Minimum image of a coordinate difference in a periodic box of side L (|d| < L on input, since both
// coordinates lie in [0, L)). Depends only on the two coordinates, so every rank computes the same bits.
inline double min_image(double d, double L, double half_L) {
  if (d > half_L) return d - L;
  if (d < -half_L) return d + L;
  return d;
}

}  // namespace granular
