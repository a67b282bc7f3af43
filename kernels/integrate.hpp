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

struct DriftStats {
  double step2 = 0;  // largest squared displacement in this step
  bool finite = true;
};

// First half of the step for particles [b, e): half kick and drift, and the largest step length (the skin check
// sums its global maximum over the steps since the last rebuild). With Pending, the previous step's second half kick is applied first
// in the same pass: v = (v + h a) + h a is exactly what kick() followed by kick_drift() computes, so deferring the
// second kick to the next step saves a pass over v and a without changing a bit.
template <int D, bool Pending = false>
inline DriftStats kick_drift(double* const* x, double* const* v, const double* const* a, std::size_t b, std::size_t e,
                             double dt, double L) {
  const double h = 0.5 * dt;
  DriftStats st;
  for (std::size_t i = b; i < e; ++i) {
    double s2 = 0.0;
    for (int k = 0; k < D; ++k) {
      double vk = v[k][i];
      if constexpr (Pending) vk += h * a[k][i];
      vk += h * a[k][i];
      v[k][i] = vk;
      const double step = vk * dt;
      s2 += step * step;
      x[k][i] = wrap(x[k][i] + step, L);
    }
    if (!(s2 <= 1e300)) st.finite = false;  // catches NaN and inf
    st.step2 = s2 > st.step2 ? s2 : st.step2;
  }
  return st;
}

// Second half kick for particles [b, e).
template <int D>
inline void kick(double* const* v, const double* const* a, std::size_t b, std::size_t e, double dt) {
  const double h = 0.5 * dt;
  for (std::size_t i = b; i < e; ++i)
    for (int k = 0; k < D; ++k) v[k][i] += h * a[k][i];
}

}  // namespace granular
