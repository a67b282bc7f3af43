// The pair loop: owner computes. Each owned particle sums the contacts in its own (id-sorted) neighbour list and
// writes only its own acceleration, so there are no atomics and the bits do not depend on thread or rank counts.
#pragma once
#include <atomic>
#include <cmath>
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

// Free flight (the engine's second gate). A particle that has had no contact since the rebuild has had a = 0 at
// every force evaluation, so every drift since moved it by the same step v dt (v as at the rebuild): a pair of such
// particles moves apart or closer along a straight line, and the rebuild can say when it could first touch.
// steps[q]: the pair of list entry q cannot touch at the force evaluations 0 .. steps[q] - 1 after the rebuild while
// neither end has had a contact (0: no such claim; the engine gives 0 to every entry with a ghost). touched, per
// particle (ghosts: 1, never free): bit 0, it has had a contact at some evaluation since the rebuild; bit 1, one of
// its owned list neighbours has. The loop sets both: at a particle's first contact, bit 0 of its own and bit 1 of
// each owned neighbour's. until[i] = the least steps[q] of i's entries: while i and all its neighbours are untouched
// (touched[i] == 0) and since < until[i], every entry of i is flying, and i is skipped whole (a[i] = 0). A contact
// found at this evaluation has not moved anything yet, so whether a reader sees its flags set already does not
// matter (relaxed atomics: no data race).
struct FreeFlight {
  const std::uint16_t* steps = nullptr;
  const std::uint16_t* until = nullptr;
  std::uint8_t* touched = nullptr;
  std::size_t nlocal = 0;
  std::uint32_t since = 0;  // evaluations since the rebuild's (that one is 0)
};

// The free-flight steps of a pair now at separation r0 (min_image(x_i - x_j)) whose drifts move it by w = s_i - s_j
// each (s = v dt, as the drift computes it). While neither particle has a contact, after n drifts the separation is
// r0 + n w up to the rounding of the n additions: at most 2 u L per coordinate, drift and particle (the sum, and
// the wrap's x + L; u = 2^-53). With rho = 2R + 1e-9 R + 65535 * 8 u L sqrt(D) (free_flight_radius), |r0 + n w| >
// rho for every n below the smaller root n* of |r0 + n w|^2 = rho^2, so the pair cannot touch at the evaluations
// 0 .. n* - 1, as long as n |w| stays below L - |r0| - 2R (no other periodic image of the pair comes near: in the
// engine the relative displacement stays below the skin, and L >= 3 (2R + skin)). Returns min(65535,
// floor(n* (1 - 1e-6)) - 1) (room for the rounding of n*; the radius covers 65535 drifts, and the claim is never
// more than n* allows); 65535 without a root (moving apart, or passing wide); 0 within rho now or for a non-finite
// n*. No branches (the signs of b and disc are coin flips).
// Marks particle i as touched (bit 0) at its first contact, and each owned list neighbour as having a touched
// neighbour (bit 1). Relaxed atomics: the force loop's threads call it concurrently.
inline void mark_touched(std::uint8_t* touched, const std::uint32_t* off, const std::uint32_t* idx, std::size_t nlocal,
                         std::size_t i) {
  using Flag = std::atomic_ref<std::uint8_t>;
  if ((Flag(touched[i]).load(std::memory_order_relaxed) & 1) != 0) return;  // not the first
  Flag(touched[i]).fetch_or(1, std::memory_order_relaxed);
  for (std::uint32_t q = off[i]; q < off[i + 1]; ++q)
    if (idx[q] < nlocal) Flag(touched[idx[q]]).fetch_or(2, std::memory_order_relaxed);
}

inline double free_flight_radius(double two_r, double L, int D) {
  return two_r + 0.5e-9 * two_r + 65535.0 * 8.0 * std::ldexp(1.0, -53) * L * std::sqrt(static_cast<double>(D));
}
template <int D>
inline std::uint16_t free_flight_steps(const double* r0, const double* w, double rho2) {
  double a2 = 0, b = 0, c0 = 0;
  for (int k = 0; k < D; ++k) {
    a2 += w[k] * w[k];
    b += r0[k] * w[k];
    c0 += r0[k] * r0[k];
  }
  c0 -= rho2;
  const double disc = b * b - a2 * c0;
  const double ns = c0 / (-b + std::sqrt(disc > 0.0 ? disc : 0.0));  // the smaller root, if b < 0 <= disc
  double first = ((b < 0.0) & (disc >= 0.0)) ? ns : 1e300;
  first = c0 > 0.0 ? first : 0.0;
  const double lo = std::floor(first * (1.0 - 1e-6)) - 1.0;
  const double claim = lo > 0.0 ? lo : 0.0;  // (a NaN goes to 0: no claim)
  return static_cast<std::uint16_t>(claim < 65535.0 ? claim : 65535.0);
}

// Accelerations of the particles idx(b) .. idx(e - 1) (idx: the identity, or the engine's list of particles that
// have neighbours).
// With Gated, entries whose gap bound (nl.gap) exceeds the displacement bound M cannot touch and are skipped
// before their neighbour is loaded: no result changes, since such a pair would add nothing. With Gated and ff, also
// the entries that free flight rules out (FreeFlight), and ff->touched is kept.
template <int D, unsigned F, class Idx, bool Gated = false>
inline void compute_accel_at(const Particles& p, const NeighborLists& nl, const ContactLaw& law, double L, Idx at,
                             std::size_t b, std::size_t e, double* const* a, ForceStats& st, double M = 0.0,
                             const FreeFlight* ff = nullptr) {
  using Flag = std::atomic_ref<std::uint8_t>;
  const std::uint16_t* fsteps = ff ? ff->steps : nullptr;
  const std::uint16_t* until = ff ? ff->until : nullptr;
  std::uint8_t* touched = ff ? ff->touched : nullptr;
  const std::size_t nlocal = ff ? ff->nlocal : 0;
  const std::uint32_t since = ff ? ff->since : 0;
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
    const std::uint8_t ti = Gated && touched ? Flag(touched[i]).load(std::memory_order_relaxed) : std::uint8_t{1};
    if (ti == 0 && since < until[i]) {  // every entry flying (FreeFlight)
      // a = 0, stored at the rebuild's evaluation only: flying at this one, i was flying (or asleep, a = 0) at the
      // one before, since claims only run out and flags are only set, so a is +0.0 already
      if (since == 0)
        for (int k = 0; k < D; ++k) a[k][i] = 0.0;
      continue;
    }
    const bool free_i = (ti & 1) == 0;
    for (std::uint32_t q = off[i]; q < off[i + 1]; ++q) {
      const std::uint32_t j = idx[q];
      if constexpr (Gated) {  // both gates in one branch (touched covers the ghosts too: 1, never free)
        const bool far = static_cast<double>(gap[q]) > M;
        if (touched) {
          const bool flying = free_i & (since < fsteps[q]) & ((Flag(touched[j]).load(std::memory_order_relaxed) & 1) == 0);
          if (far | flying) continue;
        } else if (far) continue;
      }
      double dx[D], dv[D], r2 = 0.0;
      for (int k = 0; k < D; ++k) {
        dx[k] = min_image(x[k][i] - x[k][j], L, hL);
        r2 += dx[k] * dx[k];
      }
      // most list entries do not touch: leave before loading the neighbour's velocity (contact_accel makes the
      // same test on the same bits, so this changes no result)
      if (!(r2 < law.two_r_sq)) continue;
      if constexpr (Gated) {
        if (touched) mark_touched(touched, off, idx, nlocal, i);
      }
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
