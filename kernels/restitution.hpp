// Restitution: the exact values of the linear spring-dashpot (docs/PHYSICS.md), their inverse, and the values the
// run's own kernel and time step actually produce in binary collisions.
#pragma once
#include "kernels/contact.hpp"

namespace granular {

// s: 1/2 for the `paper` convention, 1 for `literal` (see contact.hpp).
struct ExactRestitution {
  double omega0 = 0;      // natural frequency of the relative coordinate
  double b = 0;           // damping rate: xi'' + 2 b xi' + omega0^2 xi = 0
  double normal = 0;      // r_n = exp(-pi b / sqrt(omega0^2 - b^2)), 0 if overdamped
  double tangential = 0;  // r_s = exp(-2 s gamma_s t_coll)
  double effective = 0;   // the paper's angle average sqrt((r_n^2 + 2 r_s^2) / 3)
  double t_coll = 0;      // pi / sqrt(omega0^2 - b^2); pi / omega0 as the time scale if overdamped
  bool overdamped = false;
  double critical_gamma = 0;  // gamma at which b = omega0
  bool clamped = false;       // the values are the clamped model's (below)
};
// clamp = false: the linear spring-dashpot as written, whose force turns attractive before the overlap ends.
// clamp = true: the force max(0, k xi + c xi'). It reaches zero at t* while the spheres still overlap
// (b < omega0: omega_d t* = pi - 2 atan(b / omega_d), and then r_n = exp(-b t*) exactly; b >= omega0: from the two
// real roots, see restitution.cpp), and they coast apart with the velocity of t*, which is r_n. The tangential
// dashpot acts for the whole overlap, t* plus the coasting xi(t*) / (r_n v0), so r_s = exp(-2 s gamma_s t_coll)
// with that longer t_coll. Clamped contacts always separate: r_n > 0 even when overdamped.
ExactRestitution exact_restitution(double Y, double gamma, double gamma_s, double s, bool clamp = false);

// The effective restitution cannot go below this with gamma_s = ratio * gamma: 0 when ratio > 0 (r_s -> 0 with
// r_n), sqrt(2/3) when ratio = 0 (r_s = 1 whatever gamma). Both models, clamped or not.
double restitution_floor(double ratio);
// gamma (and gamma_s = ratio * gamma) giving the effective restitution r in (restitution_floor(ratio), 1]; exact
// inverse (NaN when r is at or below the floor, or needs an r_n that underflows).
double gamma_for_restitution(double r_eff, double ratio, double Y, double s);
// The same for the clamped model (bisection on gamma of exact_restitution(..., true), to round-off).
double gamma_for_restitution_clamped(double r_eff, double ratio, double Y, double s);

struct MeasuredRestitution {
  double normal = 0, tangential = 0, effective = 0;
  double normal_min = 0, normal_max = 0;  // spread over contact-onset phases
  int collisions = 0;
};
// Binary collisions with the run's own kernel (contact_accel) and integrator (kick_drift/kick) at time step dt,
// averaged over `phases` contact-onset phases and `angles` impact angles (0 to 60 degrees).
MeasuredRestitution measure_restitution(const ContactLaw& law, int dim, double dt, int phases = 16, int angles = 4);

// Largest stable time step of the integrator for the free contact oscillator (see restitution.cpp).
double stability_limit_dt(double omega0, double b);

ContactLaw make_contact_law(double R, double Y, double gamma, double gamma_s, double s, bool clamp);

}  // namespace granular
