// The pair loop: owner computes. Each owned particle sums the contacts in its own (id-sorted) neighbour list and
// writes only its own acceleration, so there are no atomics and the bits do not depend on thread or rank counts.
#pragma once
#include <cstddef>
#include <cstdint>

#include "kernels/cells.hpp"
#include "kernels/contact.hpp"
#include "kernels/integrate.hpp"

namespace granular {

struct ForceStats {
  std::uint64_t contacts = 0;  // contacts counted from both sides (pairs = contacts / 2)
  double max_overlap = 0;
  void merge(const ForceStats& o) {
    contacts += o.contacts;
    max_overlap = o.max_overlap > max_overlap ? o.max_overlap : max_overlap;
  }
};

// Accelerations of the particles idx(b) .. idx(e - 1) (idx: the identity, or the engine's list of particles that
// have neighbours).
// With Gated, entries whose gap bound (nl.gap) exceeds the displacement bound M cannot touch and are skipped
// before their neighbour is loaded: no result changes, since such a pair would add nothing.
template <int D, unsigned F, class Idx, bool Gated = false>
inline void compute_accel_at(const Particles& p, const NeighborLists& nl, const ContactLaw& law, double L, Idx at,
                             std::size_t b, std::size_t e, double* const* a, ForceStats& st, double M = 0.0) {
  const float* gap = nl.gap.data();
  const double hL = 0.5 * L;
  const std::uint32_t* off = nl.offset.data();
  const std::uint32_t* idx = nl.index.data();
  const double* x[D];
  const double* v[D];
  for (int k = 0; k < D; ++k) {
    x[k] = p.x[k].data();
    v[k] = p.v[k].data();
  }
  std::uint64_t contacts = 0;
  double worst = st.max_overlap;
  for (std::size_t iq = b; iq < e; ++iq) {
    const std::size_t i = at(iq);
    double acc[D];
    for (int k = 0; k < D; ++k) acc[k] = 0.0;
    for (std::uint32_t q = off[i]; q < off[i + 1]; ++q) {
      if constexpr (Gated) {
        if (static_cast<double>(gap[q]) > M) continue;
      }
      const std::uint32_t j = idx[q];
      double dx[D], dv[D], r2 = 0.0;
      for (int k = 0; k < D; ++k) {
        dx[k] = min_image(x[k][i] - x[k][j], L, hL);
        r2 += dx[k] * dx[k];
      }
      // most list entries do not touch: leave before loading the neighbour's velocity (contact_accel makes the
      // same test on the same bits, so this changes no result)
      if (!(r2 < law.two_r_sq)) continue;
      for (int k = 0; k < D; ++k) {
        if constexpr ((F & (kNormalDamping | kTangentialDamping)) != 0) dv[k] = v[k][i] - v[k][j];
        else dv[k] = 0.0;
      }
      const double xi = contact_accel<D, F>(law, dx, dv, acc);
      if (xi > 0.0) {
        ++contacts;
        worst = xi > worst ? xi : worst;
      }
    }
    for (int k = 0; k < D; ++k) a[k][i] = acc[k];
  }
  st.contacts += contacts;
  st.max_overlap = worst;
}

template <int D, unsigned F>
inline void compute_accel(const Particles& p, const NeighborLists& nl, const ContactLaw& law, double L,
                          std::size_t b, std::size_t e, double* const* a, ForceStats& st) {
  compute_accel_at<D, F>(p, nl, law, L, Identity{}, b, e, a, st);
}

}  // namespace granular
