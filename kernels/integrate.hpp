// Velocity Verlet, with the damping evaluated at the half-step velocity (as LAMMPS's fix nve does with its
// granular pair styles):  v += a dt/2;  x += v dt;  [a = a(x, v)];  v += a dt/2.
// Positions are wrapped into [0, L) at every drift, per particle, so the wrapped coordinate is the same whatever
// the decomposition.
#pragma once
#include <cmath>
#include <cstddef>

namespace granular {

inline double wrap(double x, double L) {
  if (x >= L) x -= L;
  else if (x < 0.0) {
    x += L;
    if (x >= L) x = 0.0;  // -tiny + L rounds to L
  }
  return x;
}

// First half of the step for particles [b, e): half kick and drift. Returns the largest squared displacement of
// this step, for the skin check.
template <int D>
inline double kick_drift(double* const* x, double* const* v, const double* const* a, std::size_t b, std::size_t e,
                         double dt, double L) {
  const double h = 0.5 * dt;
  double worst = 0.0;
  for (std::size_t i = b; i < e; ++i) {
    double s2 = 0.0;
    for (int k = 0; k < D; ++k) {
      const double vk = v[k][i] + h * a[k][i];
      v[k][i] = vk;
      const double step = vk * dt;
      s2 += step * step;
      x[k][i] = wrap(x[k][i] + step, L);
    }
    worst = s2 > worst ? s2 : worst;
  }
  return worst;
}

// Second half kick for particles [b, e).
template <int D>
inline void kick(double* const* v, const double* const* a, std::size_t b, std::size_t e, double dt) {
  const double h = 0.5 * dt;
  for (std::size_t i = b; i < e; ++i)
    for (int k = 0; k < D; ++k) v[k][i] += h * a[k][i];
}

}  // namespace granular
