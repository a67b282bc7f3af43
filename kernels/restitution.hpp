// Restitution: the exact values of the linear spring-dashpot (PHYSICS.md), their inverse, and the values the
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
};
ExactRestitution exact_restitution(double Y, double gamma, double gamma_s, double s);

// gamma (and gamma_s = ratio * gamma) giving the effective restitution r in (0, 1]; exact inverse.
double gamma_for_restitution(double r_eff, double ratio, double Y, double s);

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
