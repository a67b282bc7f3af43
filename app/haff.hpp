// Kinetic-theory predictions for a homogeneous cooling gas (internal to app/): the Enskog collision frequency and
// the Haff time (docs/PHYSICS.md), for report.json and `granular info`.
#pragma once
#include <cmath>

#include "app/scene.hpp"

namespace granular::detail {

inline constexpr double kPi = 3.14159265358979323846;

// Enskog pair correlation at contact: Carnahan-Starling in 3D, Henderson in 2D.
inline double chi_contact(double alpha, int dim) {
  return dim == 3 ? (1.0 - alpha / 2.0) / std::pow(1.0 - alpha, 3) : (1.0 - 7.0 * alpha / 16.0) / std::pow(1.0 - alpha, 2);
}
// Enskog collision frequency per particle at temperature T (T = m <v_k^2>).
inline double collision_frequency(const Scene& sc, double T) {
  const double n = static_cast<double>(sc.particles) / std::pow(sc.L, sc.dim);
  const double chi = chi_contact(sc.alpha, sc.dim);
  return sc.dim == 3 ? 16.0 * std::sqrt(kPi) * n * sc.R * sc.R * chi * std::sqrt(T / sc.mass)
                     : 4.0 * sc.R * n * chi * std::sqrt(kPi * T / sc.mass);
}
// Energy lost per collision in units of the normal relative energy (docs/PHYSICS.md): (1 - r_n^2) + w (1 - r_s^2),
// w the flux-weighted ratio of the tangential to the normal relative energy: 1 in 3D (two tangential axes), 1/2 in
// 2D (one). With contact.clamp, r_n and r_s are the clamped model's (Scene::exact).
inline double eps_loss(const Scene& sc) {
  const auto e = sc.exact();
  const double w = sc.dim == 2 ? 0.5 : 1.0;
  return (1.0 - e.normal * e.normal) + w * (1.0 - e.tangential * e.tangential);
}
// Haff time t0 (T = T_s / (1 + t/t0)^2): t0 = 2 d / (eps omega(T_s)); docs/PHYSICS.md.
inline double haff_t0(const Scene& sc, double T) { return 2.0 * sc.dim / (eps_loss(sc) * collision_frequency(sc, T)); }

}  // namespace granular::detail
