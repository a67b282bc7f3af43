// Velocity Verlet, with the damping evaluated at the half-step velocity (as LAMMPS's fix nve does with its
// granular pair styles):  v += a dt/2;  x += v dt;  [a = a(x, v)];  v += a dt/2.
// Positions are wrapped into [0, L) at every drift, per particle, so the wrapped coordinate is the same whatever
// the decomposition.
#pragma once
#include <cmath>
#include <cstddef>
#include <cstdint>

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

// First half of the step for particles idx(b) .. idx(e - 1): half kick and drift, and the largest step length (the
// skin check sums its global maximum over the steps since the last rebuild). With Pending, the previous step's second
// half kick is applied first in the same pass: v = (v + h a) + h a is exactly what kick() followed by kick_drift()
// computes, so deferring the second kick to the next step saves a pass over v and a without changing a bit.
// idx maps a position to a particle index (the identity, or the engine's list of particles that have neighbours).
template <int D, bool Pending, class Idx>
inline DriftStats kick_drift_at(double* const* x, double* const* v, const double* const* a, Idx idx, std::size_t b,
                                std::size_t e, double dt, double L) {
  const double h = 0.5 * dt;
  DriftStats st;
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
      x[k][i] = wrap(x[k][i] + step, L);
    }
    if (!(s2 <= 1e300)) st.finite = false;  // catches NaN and inf
    st.step2 = s2 > st.step2 ? s2 : st.step2;
  }
  return st;
}

struct Identity {
  std::size_t operator()(std::size_t q) const { return q; }
};

template <int D, bool Pending = false>
inline DriftStats kick_drift(double* const* x, double* const* v, const double* const* a, std::size_t b, std::size_t e,
                             double dt, double L) {
  return kick_drift_at<D, Pending>(x, v, a, Identity{}, b, e, dt, L);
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

// A particle that has no neighbour in its list feels no force until the next rebuild, so each step's kick leaves v
// as it is and its drift is x = wrap(x + v dt): `steps` such drifts, done at once when somebody needs the positions.
// This is the arithmetic kick_drift does for a = 0, bit for bit (v must not be -0.0, which the engine rules out by
// adding 0.0 when the particle goes idle), so when the drifts are done does not change a bit. Blocks of particles
// advance together so the steps of one particle (a dependency chain) overlap with those of the others (SIMD lanes).
template <int D>
inline void drift_idle(double* const* x, const double* const* v, const std::uint32_t* idx, std::size_t count,
                       std::int64_t steps, double dt, double L) {
  constexpr std::size_t B = 32, W = D * B;  // W independent chains: enough to hide the add latency
  for (std::size_t q0 = 0; q0 < count; q0 += B) {
    const std::size_t m = count - q0 < B ? count - q0 : B;
    double xs[W], s[W];
    for (int k = 0; k < D; ++k)
      for (std::size_t j = 0; j < B; ++j) {
        xs[k * B + j] = j < m ? x[k][idx[q0 + j]] : 0.0;
        s[k * B + j] = j < m ? v[k][idx[q0 + j]] * dt : 0.0;
      }
    for (std::int64_t n = 0; n < steps; ++n)
      for (std::size_t j = 0; j < W; ++j) {
        // wrap(xs + s, L) without branches
        const double y = xs[j] + s[j];
        double dn = y + L;
        dn = dn >= L ? 0.0 : dn;
        xs[j] = y >= L ? y - L : (y < 0.0 ? dn : y);
      }
    for (int k = 0; k < D; ++k)
      for (std::size_t j = 0; j < m; ++j) x[k][idx[q0 + j]] = xs[k * B + j];
  }
}

}  // namespace granular
