#include "kernels/restitution.hpp"

#include <algorithm>
#include <cmath>

#include "kernels/integrate.hpp"

namespace granular {

namespace {
constexpr double kPi = 3.14159265358979323846;
}

ContactLaw make_contact_law(double R, double Y, double gamma, double gamma_s, double s, bool clamp) {
  ContactLaw c;
  c.two_r = 2.0 * R;
  c.two_r_sq = c.two_r * c.two_r;
  c.k = s * Y;
  c.g_n = s * gamma;
  c.g_t = s * gamma_s;
  c.clamp = clamp;
  return c;
}

ExactRestitution exact_restitution(double Y, double gamma, double gamma_s, double s, bool clamp) {
  // relative coordinate (reduced mass m/2): xi'' + 2 s gamma xi' + 2 s Y xi = 0
  ExactRestitution e;
  e.omega0 = std::sqrt(2.0 * s * Y);
  e.b = s * gamma;
  e.critical_gamma = e.omega0 / s;
  e.clamped = clamp;
  const double wd2 = e.omega0 * e.omega0 - e.b * e.b;
  if (clamp) {
    // force ~ omega0^2 xi + 2 b xi'; with xi(0) = 0, xi'(0) = v0 = 1 find t* where it vanishes, the outgoing speed
    // r_n = -xi'(t*) and the overlap left xi(t*), coasted off at speed r_n
    double tstar = 0, rn = 0, xi = 0;
    if (wd2 > 1e-12 * e.omega0 * e.omega0) {
      const double wd = std::sqrt(wd2), phi = std::atan(e.b / wd);
      tstar = (kPi - 2.0 * phi) / wd;
      rn = std::exp(-e.b * tstar);
      xi = std::exp(-e.b * tstar) * std::sin(wd * tstar) / wd;
    } else if (wd2 < -1e-12 * e.omega0 * e.omega0) {
      // roots r1 > r2 of r^2 + 2 b r + omega0^2: xi = (e^{r1 t} - e^{r2 t}) / (r1 - r2), the force
      // ~ r2^2 e^{r2 t} - r1^2 e^{r1 t} vanishes at t* = 2 ln(r2 / r1) / (r1 - r2), and -xi'(t*) = (r1 / r2) e^{r1 t*}
      const double q = std::sqrt(-wd2), r1 = -e.b + q, r2 = -e.b - q;
      tstar = 2.0 * std::log(r2 / r1) / (r1 - r2);
      rn = r1 / r2 * std::exp(r1 * tstar);
      xi = (std::exp(r1 * tstar) - std::exp(r2 * tstar)) / (r1 - r2);
    } else {
      // critical: xi = t e^{-omega0 t}, force ~ e^{-omega0 t} (2 - omega0 t)
      tstar = 2.0 / e.omega0;
      rn = std::exp(-2.0);
      xi = tstar * rn;
    }
    e.overdamped = wd2 <= 0.0;
    e.normal = rn;
    e.t_coll = tstar + xi / rn;
    e.tangential = std::exp(-2.0 * s * gamma_s * e.t_coll);
  } else if (wd2 <= 0.0) {
    // overdamped or critical: the unclamped contact never separates; no imaginary frequency is formed
    e.overdamped = true;
    e.normal = 0.0;
    e.t_coll = kPi / e.omega0;
    e.tangential = std::exp(-2.0 * s * gamma_s * e.t_coll);
  } else {
    const double wd = std::sqrt(wd2);
    e.t_coll = kPi / wd;
    e.normal = std::exp(-e.b * e.t_coll);
    e.tangential = std::exp(-2.0 * s * gamma_s * e.t_coll);
  }
  e.effective = std::sqrt((e.normal * e.normal + 2.0 * e.tangential * e.tangential) / 3.0);
  return e;
}

double restitution_floor(double ratio) { return ratio > 0.0 ? 0.0 : std::sqrt(2.0 / 3.0); }

double gamma_for_restitution(double r_eff, double ratio, double Y, double s) {
  if (r_eff >= 1.0) return 0.0;
  if (!(r_eff > restitution_floor(ratio))) return NAN;
  // With gamma_s = ratio * gamma, r_s = r_n^(2 ratio); r_eff is increasing in r_n: bisect for r_n in (0, 1),
  // then invert r_n exactly: q = -ln(r_n)/pi, b = q omega0 / sqrt(1 + q^2), gamma = b / s.
  auto eff = [&](double rn) {
    const double rs = std::pow(rn, 2.0 * ratio);
    return std::sqrt((rn * rn + 2.0 * rs * rs) / 3.0);
  };
  double lo = 0.0, hi = 1.0;
  for (int it = 0; it < 200; ++it) {
    const double mid = 0.5 * (lo + hi);
    (eff(mid) < r_eff ? lo : hi) = mid;
  }
  const double rn = 0.5 * (lo + hi);
  if (!(rn > 0.0)) return NAN;
  const double q = -std::log(rn) / kPi;
  const double omega0 = std::sqrt(2.0 * s * Y);
  return q * omega0 / std::sqrt(1.0 + q * q) / s;
}

double gamma_for_restitution_clamped(double r_eff, double ratio, double Y, double s) {
  if (r_eff >= 1.0) return 0.0;
  if (!(r_eff > restitution_floor(ratio))) return NAN;
  // the clamped r_n and r_s both fall as gamma grows (r_n -> 0 as gamma -> infinity): bracket, then bisect
  auto eff = [&](double g) { return exact_restitution(Y, g, ratio * g, s, true).effective; };
  double lo = 0.0, hi = std::sqrt(2.0 * s * Y) / s;
  for (int k = 0; k < 200 && eff(hi) > r_eff; ++k) hi *= 2.0;
  if (eff(hi) > r_eff) return NAN;
  for (int it = 0; it < 200; ++it) {
    const double mid = 0.5 * (lo + hi);
    (eff(mid) > r_eff ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

double stability_limit_dt(double omega0, double b) {
  // One step of the scheme on xi'' + 2b xi' + w^2 xi = 0 maps (x_n, u_{n+1/2}) by
  // M = [[1, dt], [-dt w^2, 1 - 2 b dt - dt^2 w^2]]: det = 1 - 2 b dt, trace = 2 - 2 b dt - dt^2 w^2.
  // Jury's conditions |det| < 1 and |trace| < 1 + det give dt < 2 (sqrt(b^2 + w^2) - b) / w^2
  // (2 / w without damping); the det condition b dt < 1 is then always met.
  return 2.0 * (std::sqrt(b * b + omega0 * omega0) - b) / (omega0 * omega0);
}

namespace {

template <int D, unsigned F>
MeasuredRestitution measure_impl(const ContactLaw& law, double dt, int phases, int angles) {
  MeasuredRestitution m;
  m.normal_min = 1e300;
  m.normal_max = -1e300;
  double sum_n = 0, sum_t = 0;
  int count_t = 0;
  const double L = 1e6;  // far larger than any excursion: no periodic image matters
  const double omega0 = std::sqrt(2.0 * law.k);
  const long max_steps = static_cast<long>(200.0 * 3.14159265358979 / omega0 / dt) + 1000;
  for (int ai = 0; ai < angles; ++ai) {
    const double theta = angles > 1 ? (60.0 * ai / (angles - 1)) * kPi / 180.0 : 0.0;
    const double vn0 = 1.0, vt0 = std::tan(theta);
    for (int ph = 0; ph < phases; ++ph) {
      const double phi = (ph + 0.5) / phases;
      // particle 0 left of particle 1 along x; they approach with relative normal speed vn0 and relative
      // tangential speed vt0 (along y); contact begins at fraction phi of the first drift.
      double xs[2][3] = {{L / 2, L / 2, L / 2}, {L / 2 + law.two_r + vn0 * dt * phi, L / 2, L / 2}};
      double vs[2][3] = {{0.5 * vn0, 0.5 * vt0, 0}, {-0.5 * vn0, -0.5 * vt0, 0}};
      double as[2][3] = {{0, 0, 0}, {0, 0, 0}};
      double* xp[3] = {nullptr, nullptr, nullptr};
      double dvb[D] = {}, nb[D] = {};  // set at the touch (separated implies touched)
      bool touched = false, separated = false;
      double dva[D] = {}, na[D] = {};  // set at the separation
      for (long step = 0; step < max_steps && !separated; ++step) {
        for (int p = 0; p < 2; ++p) {
          for (int k = 0; k < D; ++k) xp[k] = &xs[p][k];
          double* vp[3] = {&vs[p][0], &vs[p][1], &vs[p][2]};
          const double* ap[3] = {&as[p][0], &as[p][1], &as[p][2]};
          kick_drift<D>(xp, vp, ap, 0, 1, dt, L);
        }
        double dx[D], dv[D];
        for (int k = 0; k < D; ++k) {
          dx[k] = xs[0][k] - xs[1][k];
          dv[k] = vs[0][k] - vs[1][k];
        }
        double a0[D] = {}, a1[D] = {};
        const double xi = contact_accel<D, F>(law, dx, dv, a0);
        double mdx[D], mdv[D];
        for (int k = 0; k < D; ++k) {
          mdx[k] = -dx[k];
          mdv[k] = -dv[k];
        }
        contact_accel<D, F>(law, mdx, mdv, a1);
        for (int k = 0; k < D; ++k) {
          as[0][k] = a0[k];
          as[1][k] = a1[k];
          vs[0][k] += 0.5 * dt * a0[k];
          vs[1][k] += 0.5 * dt * a1[k];
        }
        if (xi > 0.0 && !touched) {
          touched = true;
          // pre-collision relative velocity and normal (free flight until now)
          double r = 0;
          for (int k = 0; k < D; ++k) r += dx[k] * dx[k];
          r = std::sqrt(r);
          for (int k = 0; k < D; ++k) nb[k] = dx[k] / r;
          // the relative velocity before contact is the initial one, v0 - v1 = (vn0, vt0, 0)
          for (int k = 0; k < D; ++k) dvb[k] = k == 0 ? vn0 : (k == 1 ? vt0 : 0.0);
        } else if (touched && xi == 0.0) {
          separated = true;
          double r = 0;
          for (int k = 0; k < D; ++k) r += dx[k] * dx[k];
          r = std::sqrt(r);
          for (int k = 0; k < D; ++k) {
            na[k] = dx[k] / r;
            dva[k] = vs[0][k] - vs[1][k];
          }
        }
      }
      double rn = 0.0, rt = 0.0;
      if (separated) {
        double vnb = 0, vna = 0;
        for (int k = 0; k < D; ++k) {
          vnb += dvb[k] * nb[k];
          vna += dva[k] * na[k];
        }
        rn = -vna / vnb;
        if (vt0 != 0.0) {
          double tb = 0, ta = 0;
          for (int k = 0; k < D; ++k) {
            const double b = dvb[k] - vnb * nb[k], a = dva[k] - vna * na[k];
            tb += b * b;
            ta += a * a;
          }
          rt = std::sqrt(ta / tb);
        }
      }
      if (ai == 0) {
        sum_n += rn;
        m.normal_min = std::min(m.normal_min, rn);
        m.normal_max = std::max(m.normal_max, rn);
      }
      if (vt0 != 0.0) {
        sum_t += rt;
        ++count_t;
      }
      ++m.collisions;
    }
  }
  m.normal = sum_n / phases;
  // no tangential damping: tangential relative velocity is kept exactly (r_s = 1) whatever was measured
  m.tangential = count_t > 0 ? sum_t / count_t : 1.0;
  m.effective = std::sqrt((m.normal * m.normal + 2.0 * m.tangential * m.tangential) / 3.0);
  return m;
}

template <int D>
MeasuredRestitution dispatch_flags(const ContactLaw& law, double dt, int phases, int angles) {
  MeasuredRestitution m;
  with_contact_flags(law.flags(), [&](auto fc) { m = measure_impl<D, decltype(fc)::value>(law, dt, phases, angles); });
  return m;
}

}  // namespace

MeasuredRestitution measure_restitution(const ContactLaw& law, int dim, double dt, int phases, int angles) {
  return dim == 2 ? dispatch_flags<2>(law, dt, phases, angles) : dispatch_flags<3>(law, dt, phases, angles);
}

}  // namespace granular
