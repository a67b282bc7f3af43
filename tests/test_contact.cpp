// Analytic checks of the contact law, the restitution formulas and the integrator's own error.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <map>
#include <vector>

#include "kernels/cells.hpp"
#include "kernels/contact.hpp"
#include "kernels/density.hpp"
#include "kernels/force.hpp"
#include "kernels/fit.hpp"
#include "kernels/rng.hpp"
#include "kernels/integrate.hpp"
#include "kernels/restitution.hpp"
#include "kernels/task_loop.hpp"

#include <omp.h>

using namespace granular;

namespace {
constexpr unsigned kFull = kNormalDamping | kTangentialDamping;
}

// Hand computation: particles at distance 1.9 along (3,4,0)/5, overlap 0.1, relative velocity dv = (1, -2, 0.5).
// n = (0.6, 0.8, 0); dv.n = 0.6 - 1.6 = -1.0; v_t = dv - (dv.n) n = (1.6, -1.2, 0.5).
// paper (s = 1/2): a_i = 0.5 [Y xi n - gamma (dv.n) n - gamma_s v_t], literal: twice that.
TEST(Contact, HandComputedPairForceBothConventions) {
  const double Y = 1e5, g = 102, gs = 51;
  const double dx[3] = {1.9 * 0.6, 1.9 * 0.8, 0.0}, dv[3] = {1.0, -2.0, 0.5};
  for (double s : {0.5, 1.0}) {
    const ContactLaw c = make_contact_law(1.0, Y, g, gs, s, false);
    double a[3] = {0, 0, 0};
    const double xi = contact_accel<3, kFull>(c, dx, dv, a);
    EXPECT_NEAR(xi, 0.1, 1e-14);
    const double fn = Y * 0.1 + g * 1.0;  // Y xi - gamma (dv.n)
    const double expect[3] = {s * (fn * 0.6 - gs * 1.6), s * (fn * 0.8 + gs * 1.2), s * (-gs * 0.5)};
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(a[k], expect[k], 1e-9 * std::fabs(fn)) << "s = " << s << " k = " << k;
  }
}

// f_i = -f_j bit for bit, and across the periodic boundary through the minimum image.
TEST(Contact, NewtonThirdLawBitwiseAcrossPeriodicBoundary) {
  const double L = 50.0, hL = 25.0;
  const ContactLaw c = make_contact_law(1.0, 1e5, 102, 51, 0.5, false);
  const double xi[3] = {0.3, 10.0, 49.9}, xj[3] = {49.2, 10.7, 0.6};  // touching through x = 0 and z = 0
  const double vi[3] = {1.0, 0.2, -0.3}, vj[3] = {-0.5, 0.1, 0.4};
  double dij[3], dji[3], vij[3], vji[3];
  for (int k = 0; k < 3; ++k) {
    dij[k] = min_image(xi[k] - xj[k], L, hL);
    dji[k] = min_image(xj[k] - xi[k], L, hL);
    vij[k] = vi[k] - vj[k];
    vji[k] = vj[k] - vi[k];
  }
  EXPECT_NEAR(dij[0], 1.1, 1e-12);
  EXPECT_NEAR(dij[2], -0.7, 1e-12);
  double ai[3] = {0, 0, 0}, aj[3] = {0, 0, 0};
  const double o1 = contact_accel<3, kFull>(c, dij, vij, ai);
  const double o2 = contact_accel<3, kFull>(c, dji, vji, aj);
  EXPECT_GT(o1, 0.0);
  EXPECT_EQ(o1, o2);
  for (int k = 0; k < 3; ++k) EXPECT_EQ(ai[k], -aj[k]);
  // not touching: nothing added
  const double far[3] = {2.0001, 0, 0};
  double a0[3] = {0, 0, 0};
  EXPECT_EQ((contact_accel<3, kFull>(c, far, vij, a0)), 0.0);
  EXPECT_EQ(a0[0], 0.0);
}

// The exact restitution of both conventions at the paper's parameters (docs/PHYSICS.md has the formulas).
TEST(Restitution, ExactValuesOfBothConventions) {
  const auto p = exact_restitution(1e5, 102, 51, 0.5);
  EXPECT_NEAR(p.normal, 0.5985, 5e-4);
  EXPECT_NEAR(p.tangential, 0.5985, 5e-4);
  EXPECT_NEAR(p.t_coll, 0.01007, 1e-5);
  EXPECT_NEAR(p.critical_gamma, 632.5, 0.1);
  const auto l = exact_restitution(1e5, 102, 51, 1.0);
  EXPECT_NEAR(l.normal, 0.4791, 5e-4);
  EXPECT_NEAR(l.tangential, 0.4791, 5e-4);
  EXPECT_NEAR(l.t_coll, 0.00722, 1e-5);
  EXPECT_NEAR(l.critical_gamma, 447.2, 0.1);
  // overdamped: no rebound, no NaN
  const auto o = exact_restitution(1e5, 1000, 0, 0.5);
  EXPECT_TRUE(o.overdamped);
  EXPECT_EQ(o.normal, 0.0);
  EXPECT_TRUE(std::isfinite(o.t_coll));
}

TEST(Restitution, InverseRecoversGamma) {
  for (double s : {0.5, 1.0}) {
    const auto e = exact_restitution(1e5, 102, 51, s);
    const double g = gamma_for_restitution(e.effective, 0.5, 1e5, s);
    EXPECT_NEAR(g, 102.0, 1e-6) << "s = " << s;
  }
  EXPECT_EQ(gamma_for_restitution(1.0, 0.5, 1e5, 0.5), 0.0);
}

// Binary collisions with the run's kernel and integrator: the phase-averaged r_n approaches the exact value, with
// an error of first order in dt (0.4725 measured for an exact 0.4791 at dt = 4e-4 in the literal convention).
TEST(Restitution, MeasuredHeadOnFirstOrderInDt) {
  const ContactLaw c = make_contact_law(1.0, 1e5, 102, 51, 1.0, false);
  const auto ex = exact_restitution(1e5, 102, 51, 1.0);
  double err[3];
  const double dts[3] = {4e-4, 2e-4, 1e-4};
  for (int q = 0; q < 3; ++q) err[q] = measure_restitution(c, 3, dts[q], 32, 1).normal - ex.normal;
  EXPECT_NEAR(err[0], 0.4725 - 0.4791, 0.002);  // the measured value above
  const double order = std::log(err[0] / err[2]) / std::log(4.0);
  EXPECT_NEAR(order, 1.0, 0.3);
  EXPECT_LT(std::fabs(err[2]), 0.003);
}

TEST(Restitution, MeasuredObliqueTangentialMatchesExact) {
  const ContactLaw c = make_contact_law(1.0, 1e5, 102, 51, 0.5, false);
  const auto ex = exact_restitution(1e5, 102, 51, 0.5);
  const auto m = measure_restitution(c, 3, 5e-5, 16, 4);
  EXPECT_NEAR(m.normal, ex.normal, 0.01);
  EXPECT_NEAR(m.tangential, ex.tangential, 0.01);
  EXPECT_NEAR(m.effective, ex.effective, 0.01);
  // 2D uses the same kernel
  const auto m2 = measure_restitution(c, 2, 5e-5, 16, 4);
  EXPECT_NEAR(m2.normal, ex.normal, 0.01);
}

// Elastic contacts give back the energy up to the integrator's O(dt^2) error.
TEST(Restitution, ElasticContactRebounds) {
  const ContactLaw c = make_contact_law(1.0, 1e5, 0, 0, 0.5, false);
  const auto m = measure_restitution(c, 3, 4e-4, 16, 4);
  EXPECT_NEAR(m.normal, 1.0, 2e-3);
  EXPECT_NEAR(m.tangential, 1.0, 1e-3);  // not exactly 1: the normal turns a little during an oblique contact
}

TEST(Stability, LimitOfTheDampedOscillator) {
  // undamped: Verlet's 2 / omega0
  EXPECT_NEAR(stability_limit_dt(100.0, 0.0), 0.02, 1e-15);
  // Just below the limit a bound oscillator stays bounded, just above it grows: the run's own kick_drift and kick
  // (integrate.hpp) with a = -w^2 x - 2 b v evaluated at the half-step velocity, as the force kernel does.
  const double w = 300.0, b = 60.0, lim = stability_limit_dt(w, b);
  for (double f : {0.98, 1.02}) {
    const double dt = f * lim;
    const double x_c = 1e6;  // the spring's centre, far from the wrap at 0
    double x = x_c + 1.0, v = 0.0, acc = -w * w * 1.0;
    double* xp[1] = {&x};
    double* vp[1] = {&v};
    const double* ap[1] = {&acc};
    double peak = 0;
    for (int i = 0; i < 4000 && peak < 1e5; ++i) {
      kick_drift<1>(xp, vp, ap, 0, 1, dt, 1e300);
      acc = -w * w * (x - x_c) - 2.0 * b * v;
      kick<1>(vp, ap, 0, 1, dt);
      peak = std::max(peak, std::fabs(x - x_c));
    }
    if (f < 1) EXPECT_LT(peak, 10.0);
    else EXPECT_GT(peak, 1e5);
  }
}

// The neighbour lists hold exactly the pairs closer than the list cutoff (minimum image), each list sorted by id:
// cell sort + one-rank periodic ghost layers (copies of the last and first layer, as Slab makes them) against a
// brute-force O(N^2) search, in 3D and 2D, on a box with just 3 cells per side (the smallest allowed).
namespace {
// Random particles in a periodic box with the ghost layers Slab sends to itself on one rank: layer 0 = copies of
// the last layer, layer nl+1 = copies of the first. Sorted by cell, lists built.
struct ListState {
  CellGrid g;
  Particles p;
  NeighborLists nl;
  std::size_t n = 0, n_first = 0, n_last = 0;  // owned, and how many sit in the first / last layer
};
ListState make_list_state(int dim, double L, double rl, std::size_t n, std::uint64_t seed) {
  ListState s;
  s.g = make_grid(dim, L, rl);
  s.n = n;
  Particles& p = s.p;
  p.dim = dim;
  p.reserve_total(3 * n);
  p.nlocal = n;
  CounterRng rng(seed, static_cast<std::uint64_t>(L * 10), dim);
  for (std::size_t i = 0; i < n; ++i) {
    p.id[i] = 1000 - i;  // ids not in index order
    for (int k = 0; k < dim; ++k) {
      p.x[k][i] = L * rng.uniform(i * 3 + k);
      p.v[k][i] = rng.uniform(7 * n + i * 3 + k) - 0.5;
      p.a[k][i] = 0;
    }
  }
  std::vector<std::uint32_t> order;
  std::vector<double> scratch;
  sort_owned_by_cell(p, s.g, order, scratch, true, &s.nl.cell_start);  // the owned cell starts, from the sort
  std::vector<std::size_t> left, right;
  for (std::size_t i = 0; i < n; ++i) {
    if (s.g.global_layer(p.x[0][i]) == s.g.nc[0] - 1) left.push_back(i);
    if (s.g.global_layer(p.x[0][i]) == 0) right.push_back(i);
  }
  s.n_first = right.size();
  s.n_last = left.size();
  std::size_t at = n;
  for (auto src : {&left, &right})
    for (std::size_t i : *src) {
      p.id[at] = p.id[i];
      for (int k = 0; k < dim; ++k) {
        p.x[k][at] = p.x[k][i];
        p.v[k][at] = p.v[k][i];
      }
      ++at;
    }
  p.nghost = at - n;
  // the sort's owned starts completed with the ghosts equal a count from scratch
  NeighborLists fresh;
  index_cells(p, s.g, left.size(), fresh);
  index_cells(p, s.g, left.size(), s.nl, true);
  EXPECT_EQ(s.nl.cell_start, fresh.cell_start);
  EXPECT_EQ(s.nl.cell_start.back(), p.total());
  build_neighbor_lists(p, s.g, rl, s.nl);
  return s;
}
}  // namespace

TEST(Neighbors, ListsMatchBruteForce) {
  for (int dim : {3, 2}) {
    // dense boxes (many candidates per stencil) and dilute ones (a cell's whole stencil in one register)
    for (double L : dim == 3 ? std::vector<double>{7.9, 23.0} : std::vector<double>{7.9, 23.0, 60.0}) {
      const double rl = 2.6;
      const std::size_t n = dim == 3 ? 400 : 300;
      ListState s = make_list_state(dim, L, rl, n, 5);
      ASSERT_GE(s.g.nc[0], 3);
      const Particles& p = s.p;
      const NeighborLists& nl = s.nl;
      std::size_t pairs = 0;
      for (std::size_t i = 0; i < n; ++i) {
        std::vector<std::uint64_t> got, want;
        for (std::uint32_t q = nl.offset[i]; q < nl.offset[i + 1]; ++q) got.push_back(p.id[nl.index[q]]);
        for (std::size_t j = 0; j < n; ++j) {
          if (j == i) continue;
          double r2 = 0;
          for (int k = 0; k < dim; ++k) {
            const double d = min_image(p.x[k][i] - p.x[k][j], L, 0.5 * L);
            r2 += d * d;
          }
          if (r2 < rl * rl) want.push_back(p.id[j]);
        }
        std::sort(want.begin(), want.end());
        EXPECT_EQ(got, want) << "dim " << dim << " L " << L << " particle " << i;
        pairs += want.size();
      }
      EXPECT_GT(pairs, n / 4);  // the test means something only with many pairs
    }
  }
}

// entry_bounds (its AVX-512 path where built) gives every entry the gap bound and free-flight steps of their scalar
// formulas, bit for bit, with 0 steps for ghosts, and every particle the bucket of its nearest entry (with and
// without own shares) and its least flight steps; the same when the keys and the bounds are asked for in two calls.
TEST(Neighbors, EntryBoundsMatchTheirFormulas) {
  std::size_t between = 0;  // keys with own shares strictly between 0 and the last bucket
  for (int dim : {3, 2}) {
    for (double L : {7.9, 23.0}) {
      ListState s = make_list_state(dim, L, 2.6, dim == 3 ? 400 : 300, 11);
      const Particles& p = s.p;
      for (std::size_t i = 0; i < p.total(); ++i)
        for (int k = 0; k < dim; ++k) const_cast<Particles&>(p).v[k][i] *= 40.0;  // steps of about 0.01
      EntryBounds eb;
      eb.two_r = 2.0;
      eb.margin = 1e-9;
      eb.dt = 4e-4;
      eb.flight = true;
      const double rho = free_flight_radius(2.0, L, dim);
      eb.rho2 = rho * rho;
      eb.wake_h = 0.3 / 16;
      eb.buckets = 16;
      std::vector<std::uint16_t> key(s.n);
      entry_bounds(p, L, s.nl, eb, key.data());
      std::size_t claims = 0, ghosts = 0;
      for (std::size_t i = 0; i < s.n; ++i) {
        double g = INFINITY;
        for (std::uint32_t q = s.nl.offset[i]; q < s.nl.offset[i + 1]; ++q) {
          const std::uint32_t j = s.nl.index[q];
          double r0[3] = {0, 0, 0}, w[3] = {0, 0, 0}, r2 = 0;
          for (int k = 0; k < dim; ++k) {
            r0[k] = min_image(p.x[k][i] - p.x[k][j], L, 0.5 * L);
            r2 += r0[k] * r0[k];
            w[k] = p.v[k][i] * eb.dt - p.v[k][j] * eb.dt;
          }
          EXPECT_EQ(s.nl.gap[q], gap_bound_of(r2, 2.0, 1e-9)) << "dim " << dim << " entry " << q;
          g = std::min(g, 0.5 * (std::sqrt(r2) - 2.0) - 1e-9);
          const std::uint16_t want = j >= s.n ? 0 : (dim == 3 ? free_flight_steps<3>(r0, w, eb.rho2)
                                                                : free_flight_steps<2>(r0, w, eb.rho2));
          EXPECT_EQ(s.nl.flight[q], want) << "dim " << dim << " entry " << q;
          claims += want > 0 && want < 65535;
          ghosts += j >= s.n;
        }
        const std::uint16_t k = s.nl.offset[i + 1] == s.nl.offset[i] ? 16
                                : g < eb.wake_h ? 0
                                                : static_cast<std::uint16_t>(std::min(16.0, std::floor(g / eb.wake_h)));
        EXPECT_EQ(key[i], k) << "particle " << i;
      }
      EXPECT_GT(claims, 20u) << "dim " << dim << " L " << L;
      EXPECT_GT(ghosts, 5u);
      // as the engine calls it: the keys alone (no per-entry array written), then the bounds alone
      NeighborLists split = s.nl;
      split.gap.clear();
      split.flight.clear();
      std::vector<std::uint16_t> key2(s.n, 999);
      EntryBounds keys_only = eb;
      keys_only.bounds = false;
      entry_bounds(p, L, split, keys_only, key2.data());
      EXPECT_TRUE(split.gap.empty() && split.flight.empty());
      std::vector<std::uint16_t> least(s.n, 999);
      entry_bounds(p, L, split, eb, nullptr, least.data());
      EXPECT_EQ(key2, key);
      EXPECT_EQ(split.gap, s.nl.gap);
      EXPECT_EQ(split.flight, s.nl.flight);
      for (std::size_t i = 0; i < s.n; ++i) {  // and each particle's least flight steps (65535: an empty list)
        std::uint16_t want = 65535;
        for (std::uint32_t q = s.nl.offset[i]; q < s.nl.offset[i + 1]; ++q) want = std::min(want, s.nl.flight[q]);
        EXPECT_EQ(least[i], want) << "particle " << i;
      }
      // with own shares (step = u > 0, here about the median step: shares on both sides of 1), each key is
      // wake_gap's of the least r2 with the particle's own_share
      EntryBounds shares = keys_only;
      std::vector<double> steps;
      const double* V[3] = {p.v[0].data(), p.v[1].data(), p.v[2].data()};
      for (std::size_t i = 0; i < s.n; ++i) steps.push_back(std::sqrt(step2_of(V, i, dim, eb.dt)));
      std::nth_element(steps.begin(), steps.begin() + static_cast<std::ptrdiff_t>(s.n / 2), steps.end());
      shares.step = steps[s.n / 2];
      std::vector<std::uint16_t> key3(s.n, 999);
      entry_bounds(p, L, split, shares, key3.data());
      std::size_t below = 0;
      for (std::size_t i = 0; i < s.n; ++i) {
        double r2min = INFINITY;
        for (std::uint32_t q = s.nl.offset[i]; q < s.nl.offset[i + 1]; ++q) {
          const std::uint32_t j = s.nl.index[q];
          double r2 = 0;
          for (int k = 0; k < dim; ++k) {
            const double d = min_image(p.x[k][i] - p.x[k][j], L, 0.5 * L);
            r2 += d * d;
          }
          r2min = std::min(r2min, r2);
        }
        const double own = own_share(V, i, dim, eb.dt, shares.step);
        const double g = wake_gap(r2min, own, 2.0, 1e-9);
        const std::uint16_t k = s.nl.offset[i + 1] == s.nl.offset[i] ? 16
                                : g < eb.wake_h ? 0
                                                : static_cast<std::uint16_t>(std::min(16.0, std::floor(g / eb.wake_h)));
        EXPECT_EQ(key3[i], k) << "own shares, particle " << i;
        below += own < 1.0;
        between += k > 0 && k < 16;
      }
      EXPECT_GT(below, s.n / 4);
    }
  }
  EXPECT_GT(between, 10u);  // (the dense boxes have keys 0 and 16 only)
}

namespace {
// The wake-key tests' gas: make_list_state's dilute box (most particles asleep at first) with speeds over a decade;
// u its longest step, eb the engine's layout of 16 buckets over a half skin of 0.3 (keys only, no own shares yet).
struct WakeGas {
  ListState s;
  double L = 0, dt = 4e-4, u = 0;
  EntryBounds eb;
};
WakeGas wake_gas(int dim) {
  WakeGas g;
  g.L = dim == 3 ? 23.0 : 60.0;
  g.s = make_list_state(dim, g.L, 2.6, dim == 3 ? 400 : 300, 17);
  Particles& p = g.s.p;
  for (std::size_t i = 0; i < p.total(); ++i) {
    const double f = 5.0 + 40.0 * static_cast<double>(i % 7) / 6.0;
    double s2 = 0;
    for (int k = 0; k < dim; ++k) {
      p.v[k][i] *= f;
      s2 += (p.v[k][i] * g.dt) * (p.v[k][i] * g.dt);
    }
    g.u = std::max(g.u, std::sqrt(s2));
  }
  g.eb.two_r = 2.0;
  g.eb.margin = 1e-9;
  g.eb.dt = g.dt;
  g.eb.wake_h = 0.3 / 16;
  g.eb.buckets = 16;
  g.eb.bounds = false;
  return g;
}
}  // namespace

// The wake keys with own shares (EntryBounds::step = u > 0): a particle of key k cannot come within 2R of any of
// its list neighbours before M, growing by u a step, reaches k h, when it moves by exactly its own step and each
// neighbour by u a step straight at it (the worst case that M allows). The shares only delay keys (u = 0: the half
// gap rule), and delay some.
TEST(Neighbors, WakeKeysComeBeforeAnyContact) {
  for (int dim : {3, 2}) {
    WakeGas g = wake_gas(dim);
    auto& [s, L, dt, u, eb] = g;
    Particles& p = s.p;
    std::vector<std::uint16_t> half(s.n), own(s.n);
    entry_bounds(p, L, s.nl, eb, half.data());
    eb.step = u;
    entry_bounds(p, L, s.nl, eb, own.data());
    std::size_t later = 0, checked = 0;
    for (std::size_t i = 0; i < s.n; ++i) {
      EXPECT_GE(own[i], half[i]) << "particle " << i;
      later += own[i] > half[i];
      if (own[i] == 0) continue;  // awake at once
      const double wake_at = own[i] * eb.wake_h;  // the bucket wakes when M reaches this (16: the lists expire)
      for (std::uint32_t q = s.nl.offset[i]; q < s.nl.offset[i + 1]; ++q) {
        const std::uint32_t j = s.nl.index[q];
        double r0[3] = {0, 0, 0}, w[3] = {0, 0, 0};
        for (int k = 0; k < dim; ++k) {
          r0[k] = min_image(p.x[k][i] - p.x[k][j], L, 0.5 * L);
          w[k] = p.v[k][i] * dt;
        }
        // the first step at which they may touch: i's own path, j up to k u closer
        for (int k = 1; k * u <= 16 * eb.wake_h; ++k) {  // until the lists expire (M at their half skin)
          double d2 = 0;
          for (int c = 0; c < dim; ++c) d2 += (r0[c] + k * w[c]) * (r0[c] + k * w[c]);
          if (std::sqrt(d2) - k * u < 2.0) {
            EXPECT_GE(k * u, wake_at) << "dim " << dim << " particle " << i << " entry " << q << " step " << k;
            ++checked;
            break;
          }
        }
      }
    }
    EXPECT_GT(later, s.n / 10) << "dim " << dim;
    EXPECT_GT(checked, s.n / 10) << "dim " << dim;
  }
}

// The pair keys (pair_wake_keys): never below entry_bounds' keys with own shares, later for many, and a particle of
// key k still cannot come within 2R of a list neighbour before M (growing by u a step) reaches k h, when it moves on
// its own path and the neighbour on its own path until its own bucket wakes (a ghost: from the start), then up to u a
// step straight at it. Tight for some: the first such contact within two buckets of the wake.
TEST(Neighbors, PairWakeKeysComeBeforeAnyContact) {
  for (int dim : {3, 2}) {
    WakeGas g = wake_gas(dim);
    auto& [s, L, dt, u, eb] = g;
    Particles& p = s.p;
    eb.step = u;
    std::vector<std::uint16_t> own(s.n), pair(s.n);
    entry_bounds(p, L, s.nl, eb, own.data());
    pair = own;
    pair_wake_keys(p, L, s.nl, eb, pair.data());
    const double expire = 16 * eb.wake_h;  // M at the lists' half skin
    std::size_t later = 0, checked = 0, tight = 0;
    for (std::size_t i = 0; i < s.n; ++i) {
      EXPECT_GE(pair[i], own[i]) << "particle " << i;
      later += pair[i] > own[i];
      if (pair[i] == 0) continue;
      const double wake_at = pair[i] * eb.wake_h;
      for (std::uint32_t q = s.nl.offset[i]; q < s.nl.offset[i + 1]; ++q) {
        const std::uint32_t j = s.nl.index[q];
        const double woke = j < s.n ? pair[j] * eb.wake_h : 0.0;  // M at which j's bucket wakes
        double r0[3] = {0, 0, 0};
        for (int k = 0; k < dim; ++k) r0[k] = min_image(p.x[k][i] - p.x[k][j], L, 0.5 * L);
        for (int k = 1; k * u <= expire; ++k) {
          const int kj = std::min(k, static_cast<int>(std::ceil(woke / u)));  // j's steps on its own path
          double d2 = 0;
          for (int c = 0; c < dim; ++c) {
            const double d = r0[c] + k * p.v[c][i] * dt - kj * p.v[c][j] * dt;
            d2 += d * d;
          }
          if (std::sqrt(d2) - (k - kj) * u < 2.0) {
            EXPECT_GE(k * u, wake_at)
                << "dim " << dim << " particle " << i << " entry " << q << " step " << k;
            ++checked;
            tight += k * u < wake_at + 2 * eb.wake_h;
            break;
          }
        }
      }
    }
    EXPECT_GT(later, s.n / 20) << "dim " << dim;
    EXPECT_GT(checked, s.n / 20) << "dim " << dim;
    EXPECT_GT(tight, checked / 10) << "dim " << dim << " later " << later << " checked " << checked
                                   << " tight " << tight;
  }
}

// Sorting the range that is nobody's ghost by a key (what the engine does at each rebuild, with the wake
// bucket) keeps each group's order, each particle's list (as ids) and every acceleration, bit for bit.
TEST(Neighbors, PartitionByKeyKeepsListsAndForces) {
  for (int dim : {3, 2}) {
    const double L = dim == 3 ? 40.0 : 60.0, rl = 2.6;  // about half the particles without neighbours
    ListState s = make_list_state(dim, L, rl, dim == 3 ? 400 : 300, 9);
    ContactLaw law;
    auto state = [&](const ListState& t) {  // per id: its list as ids, its acceleration
      std::map<std::uint64_t, std::pair<std::vector<std::uint64_t>, std::vector<double>>> m;
      double* a[3] = {const_cast<double*>(t.p.a[0].data()), const_cast<double*>(t.p.a[1].data()),
                      const_cast<double*>(t.p.a[2].data())};
      ForceStats st;
      if (dim == 3)
        compute_accel<3, kFull>(t.p, t.nl, law, L, 0, t.n, a, st);
      else
        compute_accel<2, kFull>(t.p, t.nl, law, L, 0, t.n, a, st);
      for (std::size_t i = 0; i < t.n; ++i) {
        auto& e = m[t.p.id[i]];
        for (std::uint32_t q = t.nl.offset[i]; q < t.nl.offset[i + 1]; ++q)
          e.first.push_back(t.p.id[t.nl.index[q]]);
        for (int k = 0; k < dim; ++k) e.second.push_back(t.p.a[k][i]);
      }
      return std::make_pair(m, st.contacts);
    };
    const auto before = state(s);
    ASSERT_GT(before.second, 10u);  // contacts exist, so the accelerations say something
    const std::size_t b = s.n_first, e = s.n - s.n_last;
    // key: 2 for an empty list, 1 for one neighbour, 0 for more (so the groups are not in index order)
    auto key_of = [&](std::size_t i) {
      const std::uint32_t c = s.nl.offset[i + 1] - s.nl.offset[i];
      return static_cast<std::uint16_t>(c == 0 ? 2 : (c == 1 ? 1 : 0));
    };
    std::vector<std::uint16_t> key(s.n);
    std::vector<std::vector<std::uint64_t>> groups_before(3), groups_after(3);
    for (std::size_t i = 0; i < s.n; ++i) key[i] = key_of(i);
    for (std::size_t i = b; i < e; ++i) groups_before[key[i]].push_back(s.p.id[i]);
    for (const auto& g : groups_before) ASSERT_FALSE(g.empty());
    std::vector<double> scratch;
    std::size_t starts[4];
    std::vector<std::uint32_t> order;
    partition_by_key(s.p, s.nl, b, e, key.data(), 3, starts, order, scratch);
    EXPECT_EQ(starts[0], b);
    EXPECT_EQ(starts[3], e);
    for (int k = 0; k < 3; ++k) {
      EXPECT_EQ(starts[k + 1] - starts[k], groups_before[k].size());
      for (std::size_t i = starts[k]; i < starts[k + 1]; ++i) {
        EXPECT_EQ(key_of(i), k) << "position " << i;
        groups_after[k].push_back(s.p.id[i]);
      }
    }
    EXPECT_EQ(groups_after, groups_before);
    const auto after = state(s);
    EXPECT_EQ(after.second, before.second);
    EXPECT_TRUE(after.first == before.first) << "dim " << dim;
  }
}

// The rebuild's kernels cut their loops into parts run as tasks (kernels/task_loop.hpp); neither the cut nor the
// order changes an output. Two and three threads (several parts, in any order; the cell sort by shares of the
// cells) against one (one part; the cell sort a single pass): the cell sort, the lists, the gap pass and the wake
// partition give the same ids, positions, offsets, entries and gaps.
TEST(Neighbors, TeamSplitChangesNoOutput) {
  const int saved = omp_get_max_threads();
  omp_set_num_threads(3);
  for (int dim : {3, 2}) {
    auto run = [&] {
      ListState s = make_list_state(dim, 23.0, 2.6, dim == 3 ? 400 : 300, 13);
      EntryBounds eb;
      eb.two_r = 2.0;
      eb.margin = 1e-9;
      eb.dt = 4e-4;
      eb.flight = true;
      const double rho = free_flight_radius(2.0, 23.0, dim);
      eb.rho2 = rho * rho;
      eb.wake_h = 0.05;
      eb.buckets = 16;
      std::vector<std::uint16_t> key(s.n);
      eb.bounds = false;  // as the engine does: the keys, the partition, then the bounds in the new order
      entry_bounds(s.p, 23.0, s.nl, eb, key.data());
      std::vector<double> scratch;
      std::size_t starts[18];  // keys 0..16: bucket 16 for an empty list
      std::vector<std::uint32_t> order;
      partition_by_key(s.p, s.nl, s.n_first, s.n - s.n_last, key.data(), 17, starts, order, scratch);
      eb.bounds = true;
      entry_bounds(s.p, 23.0, s.nl, eb, nullptr);
      return std::make_tuple(std::vector<std::uint64_t>(s.p.id.begin(), s.p.id.begin() + s.n),
                             std::vector<double>(s.p.x[0].begin(), s.p.x[0].begin() + s.n), s.nl.offset, s.nl.index,
                             s.nl.gap, s.nl.flight);
    };
    omp_set_num_threads(1);
    const auto one = run();  // one thread: the one-pass cell sort
    EXPECT_GT(std::get<3>(one).size(), 100u);  // many entries
    for (int t : {2, 3}) {
      omp_set_num_threads(t);
      EXPECT_TRUE(run() == one) << "dim " << dim << ", " << t << " threads";
    }
  }
  omp_set_num_threads(saved);
}

// With the accelerations dead (every rebuild inside the run), the sort and the partition leave a unpermuted and use
// its storage as their scratch: the ids, positions, velocities and lists come out bit for bit as with a live, and the
// caller's scratch array is never allocated.
TEST(Neighbors, DeadAccelerationsServeAsScratch) {
  for (int dim : {3, 2}) {
    const double L = dim == 3 ? 40.0 : 60.0, rl = 2.6;
    ListState live = make_list_state(dim, L, rl, dim == 3 ? 400 : 300, 11), dead = live;
    const std::size_t b = live.n_first, e = live.n - live.n_last;
    std::vector<std::uint16_t> key(live.n);
    for (std::size_t i = 0; i < live.n; ++i)
      key[i] = static_cast<std::uint16_t>((live.nl.offset[i + 1] - live.nl.offset[i]) % 3);
    std::size_t s_live[4], s_dead[4];
    std::vector<std::uint32_t> o_live, o_dead;
    std::vector<double> sc_live, sc_dead;
    partition_by_key(live.p, live.nl, b, e, key.data(), 3, s_live, o_live, sc_live, true);
    partition_by_key(dead.p, dead.nl, b, e, key.data(), 3, s_dead, o_dead, sc_dead, false);
    EXPECT_TRUE(sc_dead.empty());
    EXPECT_FALSE(sc_live.empty());
    EXPECT_TRUE(std::equal(s_live, s_live + 4, s_dead));
    auto same = [&](const ListState& x, const ListState& y) {
      for (std::size_t i = 0; i < x.n; ++i) {
        if (x.p.id[i] != y.p.id[i]) return false;
        for (int k = 0; k < dim; ++k)
          if (std::memcmp(&x.p.x[k][i], &y.p.x[k][i], 8) != 0 || std::memcmp(&x.p.v[k][i], &y.p.v[k][i], 8) != 0)
            return false;
      }
      return x.nl.offset == y.nl.offset && x.nl.index == y.nl.index;
    };
    EXPECT_TRUE(same(live, dead)) << "partition, dim " << dim;
    // the cell sort of a shuffled copy
    for (auto* t : {&live, &dead})
      for (std::size_t i = 0; i + 1 < t->n; i += 2) {
        std::swap(t->p.id[i], t->p.id[i + 1]);
        for (int k = 0; k < dim; ++k) {
          std::swap(t->p.x[k][i], t->p.x[k][i + 1]);
          std::swap(t->p.v[k][i], t->p.v[k][i + 1]);
        }
      }
    sc_live.clear();
    sc_dead.clear();
    sort_owned_by_cell(live.p, live.g, o_live, sc_live, true);
    sort_owned_by_cell(dead.p, dead.g, o_dead, sc_dead, false);
    EXPECT_TRUE(sc_dead.empty());
    EXPECT_TRUE(same(live, dead)) << "sort, dim " << dim;
  }
}

// The free-flight bound (kernels/force.hpp): pairs drifted with the integrator's own arithmetic (x = wrap(x + v dt),
// a = 0) in a periodic box; free_flight_steps(r0, w) must never claim an evaluation at which the pair touches (the
// force loop would skip a contact) while the pair's relative displacement stays below L / 4 (the bound's domain:
// no other periodic image comes near; the engine rebuilds after at most a skin), and for head-on pairs it must be tight (within 3 steps of the first touch):
// otherwise the gate would be right but useless. Moving apart: 65535; within rho now: 0.
TEST(FreeFlight, StepsNeverPassAContact) {
  const CounterRng rng(77, 0, 0);
  const double dt = 4e-4, two_r = 2.0;
  std::uint64_t ctr = 0;
  auto uni = [&](double lo, double hi) { return lo + (hi - lo) * rng.uniform(ctr++); };
  for (int dim : {3, 2}) {
    const double L = 20.0, hL = 0.5 * L;
    const double rho = free_flight_radius(two_r, L, dim), rho2 = rho * rho;
    int touched = 0, head_on = 0;
    for (int pair = 0; pair < 1500; ++pair) {
      const bool straight = pair % 3 == 0;  // a third head-on, the rest at any angle
      double n0[3] = {0, 0, 0}, norm = 0;
      for (int k = 0; k < dim; ++k) {
        n0[k] = uni(-1, 1);
        norm += n0[k] * n0[k];
      }
      norm = std::sqrt(norm);
      const double dist = uni(2.0005, 2.7);
      double xi[3] = {0, 0, 0}, xj[3] = {0, 0, 0}, si[3] = {0, 0, 0}, sj[3] = {0, 0, 0};
      for (int k = 0; k < dim; ++k) {
        xj[k] = uni(0, L);
        xi[k] = wrap(xj[k] + dist * n0[k] / norm, L);  // i sits at xj + dist n
        if (straight) {  // closing along -n, each at its own speed
          si[k] = -uni(0.5, 6.0) * n0[k] / norm * dt;
          sj[k] = 0.0;
        } else {
          si[k] = uni(-8, 8) * dt;
          sj[k] = uni(-8, 8) * dt;
        }
      }
      if (straight) sj[0] = 0.0;
      double r0[3] = {0, 0, 0}, w[3] = {0, 0, 0};
      for (int k = 0; k < dim; ++k) {
        r0[k] = min_image(xi[k] - xj[k], L, hL);
        w[k] = si[k] - sj[k];
      }
      const std::uint16_t claim = dim == 3 ? free_flight_steps<3>(r0, w, rho2) : free_flight_steps<2>(r0, w, rho2);
      // drift until the first evaluation at which they touch (as the force loop tests it), or a relative
      // displacement of L / 4
      const double wn = std::sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
      int first = -1;
      for (int n = 0; n * wn <= 0.25 * L && first < 0; ++n) {
        double r2 = 0;
        for (int k = 0; k < dim; ++k) {
          const double d = min_image(xi[k] - xj[k], L, hL);
          r2 += d * d;
        }
        if (r2 < two_r * two_r) first = n;
        for (int k = 0; k < dim; ++k) {
          xi[k] = wrap_select(xi[k] + si[k], L);
          xj[k] = wrap_select(xj[k] + sj[k], L);
        }
      }
      if (first >= 0) {
        ++touched;
        EXPECT_LE(claim, first) << "dim " << dim << " pair " << pair << ": claimed " << claim << " steps, touched at "
                                << first;
        if (straight) {
          ++head_on;
          EXPECT_GE(claim + 3, first) << "dim " << dim << " pair " << pair << ": head-on bound not tight";
        }
      }
    }
    EXPECT_GT(touched, 500) << "the test means something only with many contacts";
    EXPECT_GT(head_on, 300);
    // moving apart along the line, and already within rho
    const double apart[3] = {2.3, 0, 0}, out[3] = {1e-3, 0, 0}, near[3] = {0.5 * (two_r + rho), 0, 0};
    EXPECT_EQ(free_flight_steps<3>(apart, out, rho2), 65535);
    EXPECT_EQ(free_flight_steps<3>(near, out, rho2), 0);
    const double in[3] = {-1e-3, 0, 0};
    EXPECT_EQ(free_flight_steps<3>(near, in, rho2), 0);
    // closing head-on from 2.3 at 1e-3 per drift: touches after 300 drifts; the claim is just below
    const std::uint16_t c = free_flight_steps<3>(apart, in, rho2);
    EXPECT_LE(c, 300);
    EXPECT_GE(c, 297);
  }
}

// Near the claim's cap: head-on pairs whose first touch n* lies just below, at and above 65000 and 65535 (and far
// beyond). The claim never reaches an evaluation at which the pair touches (drifted with the integrator's own
// arithmetic), stays within 3 of it below the cap, and is the cap (65535) only where n* allows it. The same through
// entry_bounds (its AVX-512 path where built).
TEST(FreeFlight, ClaimIsTrueNearTheCap) {
  const double dt = 4e-4, two_r = 2.0, L = 40.0, hL = 0.5 * L;
  const double rho = free_flight_radius(two_r, L, 3), rho2 = rho * rho;
  const double speed = 5e-3;  // each particle's, towards the other: the gap closes by 2 speed dt a drift
  const double w = 2.0 * speed * dt;
  const std::vector<double> targets = {64990.4, 64999.7, 65000.0, 65000.6, 65100.2, 65400.9, 65533.5, 65534.8,
                                       65535.0, 65535.5, 65536.2, 65537.0, 66000.3, 70000.0};
  Particles p;
  p.dim = 3;
  p.reserve_total(2 * targets.size());
  std::vector<std::uint16_t> want(targets.size());
  for (std::size_t c = 0; c < targets.size(); ++c) {
    const double d = rho + targets[c] * w;  // the pair's distance now
    double xi[3] = {5.0 + 2.5 * static_cast<double>(c), 10.0, 20.0}, xj[3] = {xi[0], 10.0 + d, 20.0};
    const double vi[3] = {0, speed, 0}, vj[3] = {0, -speed, 0};
    const double si[3] = {0, vi[1] * dt, 0}, sj[3] = {0, vj[1] * dt, 0};
    double r0[3], wv[3];
    for (int k = 0; k < 3; ++k) {
      r0[k] = min_image(xi[k] - xj[k], L, hL);
      wv[k] = si[k] - sj[k];
    }
    const std::uint16_t claim = free_flight_steps<3>(r0, wv, rho2);
    want[c] = claim;
    for (std::size_t e = 0; e < 2; ++e) {
      const std::size_t q = 2 * c + e;
      p.id[q] = q;
      for (int k = 0; k < 3; ++k) {
        p.x[k][q] = e == 0 ? xi[k] : xj[k];
        p.v[k][q] = e == 0 ? vi[k] : vj[k];
        p.a[k][q] = 0.0;
      }
    }
    int first = -1;
    for (int n = 0; n < 80000 && first < 0; ++n) {
      double r2 = 0;
      for (int k = 0; k < 3; ++k) {
        const double dk = min_image(xi[k] - xj[k], L, hL);
        r2 += dk * dk;
      }
      if (r2 < two_r * two_r) first = n;
      for (int k = 0; k < 3; ++k) {
        xi[k] = wrap_select(xi[k] + si[k], L);
        xj[k] = wrap_select(xj[k] + sj[k], L);
      }
    }
    ASSERT_GE(first, 0) << "target " << targets[c];
    EXPECT_LE(claim, first) << "n* " << targets[c] << ": claimed " << claim << ", touched at " << first;
    EXPECT_GE(claim + 3, std::min(first, 65535)) << "n* " << targets[c] << ": not tight";
    if (first < 65535) {
      EXPECT_LT(claim, 65535) << "n* " << targets[c] << ": the cap claims past the touch";
    }
  }
  p.nlocal = 2 * targets.size();
  // the pairs' lists: entry (2c, 2c + 1) and its mirror
  NeighborLists nl;
  nl.offset.assign(p.nlocal + 1, 0);
  for (std::size_t q = 0; q < p.nlocal; ++q) nl.offset[q + 1] = static_cast<std::uint32_t>(q + 1);
  nl.index.resize(p.nlocal);
  for (std::size_t q = 0; q < p.nlocal; ++q) nl.index[q] = static_cast<std::uint32_t>(q ^ 1u);
  EntryBounds eb;
  eb.two_r = two_r;
  eb.margin = 1e-9;
  eb.dt = dt;
  eb.flight = true;
  eb.rho2 = rho2;
  eb.wake_h = 0.3 / 16;
  eb.buckets = 16;
  std::vector<std::uint16_t> key(p.nlocal);
  entry_bounds(p, L, nl, eb, key.data());
  for (std::size_t c = 0; c < targets.size(); ++c) {
    EXPECT_EQ(nl.flight[2 * c], want[c]) << "entry_bounds, n* " << targets[c];
    EXPECT_EQ(nl.flight[2 * c + 1], want[c]) << "entry_bounds (mirror), n* " << targets[c];
  }
}

// first_non_finite (every rebuild's check of the positions) finds the first particle with a NaN or infinite
// coordinate in any component, on the threads; n when all are finite.
TEST(Integrator, FirstNonFinitePosition) {
  std::vector<double> x0(1001), x1(1001), x2(1001);
  for (std::size_t i = 0; i < x0.size(); ++i) x0[i] = x1[i] = x2[i] = 0.01 * static_cast<double>(i);
  const double* x[3] = {x0.data(), x1.data(), x2.data()};
  EXPECT_EQ(first_non_finite(x, 3, x0.size()), x0.size());
  for (const double bad : {NAN, INFINITY, -INFINITY}) {
    x2[700] = bad;
    x1[999] = bad;
    EXPECT_EQ(first_non_finite(x, 3, x0.size()), 700u) << bad;
    EXPECT_EQ(first_non_finite(x, 2, x0.size()), 999u) << bad;  // 2D: x2 not looked at
    x2[700] = x1[999] = 1.0;
  }
}

// The positions after `steps` stepped drifts (kick_drift_at with a = 0) and after drift_idle, from the same start:
// the particles of list (or all of them, dense, when list is null).
struct TwoDrifts {
  std::vector<double> stepped[3], idle[3];
};
TwoDrifts drift_both_ways(const std::vector<double> (&xs)[3], const std::vector<double> (&vs)[3], int dim,
                          std::int64_t steps, double dt, double L, const std::vector<std::uint32_t>* list) {
  TwoDrifts r;
  std::vector<double> v1[3], as[3];
  for (int k = 0; k < 3; ++k) {
    r.stepped[k] = r.idle[k] = xs[k];
    v1[k] = vs[k];
    as[k].assign(xs[k].size(), 0.0);
  }
  double* xp1[3] = {r.stepped[0].data(), r.stepped[1].data(), r.stepped[2].data()};
  double* xp2[3] = {r.idle[0].data(), r.idle[1].data(), r.idle[2].data()};
  double* vp1[3] = {v1[0].data(), v1[1].data(), v1[2].data()};
  const double* vc[3] = {vs[0].data(), vs[1].data(), vs[2].data()};
  const double* ap[3] = {as[0].data(), as[1].data(), as[2].data()};
  auto at = [&](std::size_t q) { return static_cast<std::size_t>((*list)[q]); };
  const std::size_t m = list ? list->size() : xs[0].size();
  for (std::int64_t st = 0; st < steps; ++st) {
    if (!list) dim == 3 ? (void)kick_drift_at<3, true>(xp1, vp1, ap, Identity{}, 0, m, dt, L)
                        : (void)kick_drift_at<2, true>(xp1, vp1, ap, Identity{}, 0, m, dt, L);
    else dim == 3 ? (void)kick_drift_at<3, true>(xp1, vp1, ap, at, 0, m, dt, L)
                  : (void)kick_drift_at<2, true>(xp1, vp1, ap, at, 0, m, dt, L);
  }
  if (!list) dim == 3 ? drift_idle<3>(xp2, vc, Identity{}, 0, m, steps, dt, L) : drift_idle<2>(xp2, vc, Identity{}, 0, m, steps, dt, L);
  else dim == 3 ? drift_idle<3>(xp2, vc, at, 0, m, steps, dt, L) : drift_idle<2>(xp2, vc, at, 0, m, steps, dt, L);
  return r;
}

// Catching up the particles with no neighbours (drift_idle, n drifts at once) is bit for bit what n steps of the
// integrator do to them (a = 0), wraps across the periodic boundary included.
TEST(Integrator, IdleDriftEqualsSteppedDrift) {
  for (int dim : {3, 2}) {
    const double L = 3.0, dt = 1e-2;
    const std::size_t n = 77;  // not a multiple of the block
    std::vector<double> xs[3], vs[3];
    std::vector<std::uint32_t> idx;
    CounterRng rng(3, 4, dim);
    for (int k = 0; k < 3; ++k) {
      xs[k].resize(2 * n);
      vs[k].resize(2 * n);
    }
    for (std::size_t i = 0; i < 2 * n; ++i)
      for (int k = 0; k < dim; ++k) {
        xs[k][i] = L * rng.uniform(i * 3 + k);
        vs[k][i] = 40.0 * (rng.uniform(1000 + i * 3 + k) - 0.5);  // up to 0.2 per step: many wraps
      }
    vs[0][1] = 0.0;
    xs[0][3] = 0.0;
    vs[0][3] = -1e-300;  // -tiny + L rounds to L: the wrap's special case
    for (std::size_t i = 1; i < 2 * n; i += 2) idx.push_back(static_cast<std::uint32_t>(i));  // every other one
    for (std::int64_t steps : {0, 1, 7, 300}) {
      const TwoDrifts r = drift_both_ways(xs, vs, dim, steps, dt, L, &idx);
      const std::vector<double>(&x1)[3] = r.stepped;
      const std::vector<double>(&x2)[3] = r.idle;
      for (std::size_t i = 0; i < 2 * n; ++i)
        for (int k = 0; k < dim; ++k) {
          EXPECT_EQ(std::memcmp(&x1[k][i], &x2[k][i], sizeof(double)), 0)
              << "dim " << dim << " steps " << steps << " particle " << i << " " << x1[k][i] << " " << x2[k][i];
          EXPECT_TRUE(x2[k][i] >= 0.0 && x2[k][i] < L);
        }
    }
  }
}

// The same in a box of the paper's size at its speeds, where most coordinates take drift_idle's closed form, and
// at the cases that bound it: ends just across a power of two (up and down), starts on one, rounding ties (an odd
// and an even start), a step of 0, coordinates near 0 and near L; dense and through an index list.
TEST(Integrator, IdleDriftClosedFormEqualsSteppedDrift) {
  const double L = 153.6, dt = 0x1p-11;  // dt a power of two: v = s / dt gives the step s exactly
  const std::size_t n = 1003;
  std::vector<double> xs[3], vs[3];
  CounterRng rng(5, 6, 3);
  for (int k = 0; k < 3; ++k) {
    xs[k].resize(n);
    vs[k].resize(n);
  }
  const double u64 = 0x1p-46;  // the ulp in [64, 128)
  for (std::size_t i = 0; i < n; ++i)
    for (int k = 0; k < 3; ++k) {
      const std::uint64_t c = i * 3 + static_cast<std::uint64_t>(k);
      double x = L * rng.uniform(c), s = 0.008 * (rng.uniform(5000 + c) - 0.5);
      switch ((i + static_cast<std::size_t>(k)) % 12) {
        case 0: x = 64.0 - 20.5 * std::fabs(s); s = std::fabs(s); break;       // up across 64 within 21 steps
        case 1: x = 64.0 + 20.5 * std::fabs(s); s = -std::fabs(s); break;      // down across 64
        case 2: x = 64.0; s = -std::fabs(s); break;                            // from a power of two, down
        case 3: x = 64.0 + 1001.0 * u64; s = 12345.5 * u64; break;            // a tie from an odd start
        case 4: x = 64.0 + 1000.0 * u64; s = 12345.5 * u64; break;            // a tie from an even start
        case 5: x = 100.0 + 1001.0 * u64; s = -12344.5 * u64; break;          // a tie, down
        case 6: s = 0.0; break;
        case 7: x = 1e-3 * rng.uniform(9000 + c); break;                       // near 0: many binades, wraps
        case 8: x = L - 1e-3 * rng.uniform(9000 + c); s = std::fabs(s); break; // across L
        // down onto 64 exactly in 9 (21) steps of -1000 ulps inside [64, 128), where the next step's -1000.3
        // ulps rounds on the finer grid below 64: the end is not 64 + 9 (21) increments
        case 9: x = 64.0 + 9000.0 * u64; s = -1000.3 * u64; break;
        case 10: x = 64.0 + 21000.0 * u64; s = -1000.3 * u64; break;
        default: break;
      }
      xs[k][i] = x;
      vs[k][i] = s / dt;
    }
  std::vector<std::uint32_t> list;
  for (std::size_t i = 0; i < n; i += 2) list.push_back(static_cast<std::uint32_t>(i));
  for (std::int64_t steps : {8, 9, 21, 75, 1000}) {
    for (bool dense : {true, false}) {
      const TwoDrifts r = drift_both_ways(xs, vs, 3, steps, dt, L, dense ? nullptr : &list);
      const std::vector<double>(&x1)[3] = r.stepped;
      const std::vector<double>(&x2)[3] = r.idle;
      for (std::size_t i = 0; i < n; ++i)
        for (int k = 0; k < 3; ++k)
          EXPECT_EQ(std::memcmp(&x1[k][i], &x2[k][i], sizeof(double)), 0)
              << "steps " << steps << (dense ? " dense" : " listed") << " particle " << i << " case "
              << (i + static_cast<std::size_t>(k)) % 12 << ": " << x1[k][i] << " " << x2[k][i];
    }
  }
}

// The cooling fit recovers known parameters from a synthetic law with 1% multiplicative noise, and its error bars
// cover the truth (3 stderr); with beta held at 2 it recovers t_c of a beta = 2 law.
TEST(Fit, CoolingLawRecovered) {
  CounterRng rng(11, 0, 0);
  for (double beta : {2.0, 1.4}) {
    std::vector<double> t, E;
    for (int i = 0; i <= 120; ++i) {
      const double ti = 5.0 + i * 2.0;
      t.push_back(ti);
      E.push_back(1000.0 / std::pow(1.0 + (ti - 5.0) / 30.0, beta) * (1.0 + 0.01 * rng.normal(i)));
    }
    const CoolingFit f = fit_cooling(t, E, 5.0, 250.0);
    ASSERT_TRUE(f.ok);
    EXPECT_LT(std::fabs(f.beta - beta), 3 * f.beta_stderr + 1e-9) << f.beta << " +- " << f.beta_stderr;
    EXPECT_LT(std::fabs(f.t_c - 30.0), 3 * f.t_c_stderr + 1e-9) << f.t_c << " +- " << f.t_c_stderr;
    EXPECT_LT(f.beta_stderr, 0.05);
    if (beta == 2.0) {
      const CoolingFit g = fit_cooling(t, E, 5.0, 250.0, 2.0);
      ASSERT_TRUE(g.ok);
      EXPECT_EQ(g.beta, 2.0);
      EXPECT_LT(std::fabs(g.t_c - 30.0), 3 * g.t_c_stderr + 1e-9);
    }
  }
  // too few points: no fit
  EXPECT_FALSE(fit_cooling({1, 2, 3}, {3, 2, 1}, 0, 10).ok);
}

// The paper's Eq. (1) from t = 0 with E(0) held: log-spaced samples of E0 / (1 + t/t_c)^beta with 1% noise give
// beta and t_c within 3 stderr, and E_s is the held value exactly; the log-log slope over the last decade is
// -beta t/(t + t_c) averaged there, so it approaches beta only for t >> t_c (here t_c = 3, last decade from 100:
// 0.96 beta to 1.0 beta).
TEST(Fit, EquationOneFromZeroWithEnergyHeld) {
  CounterRng rng(5, 0, 0);
  for (double beta : {1.5, 2.0}) {
    std::vector<double> t{0.0}, E{600.0};
    for (int i = 0; i < 60; ++i) {
      const double ti = 0.05 * std::pow(1000.0 / 0.05, i / 59.0);
      t.push_back(ti);
      E.push_back(600.0 / std::pow(1.0 + ti / 3.0, beta) * (1.0 + 0.01 * rng.normal(i)));
    }
    const CoolingFit f = fit_cooling(t, E, 0.0, 1000.0, NAN, 600.0);
    ASSERT_TRUE(f.ok);
    EXPECT_EQ(f.E_s, 600.0);
    EXPECT_EQ(f.t_lo, 0.0);
    EXPECT_LT(std::fabs(f.beta - beta), 3 * f.beta_stderr + 1e-9) << f.beta << " +- " << f.beta_stderr;
    EXPECT_LT(std::fabs(f.t_c - 3.0), 3 * f.t_c_stderr + 1e-9) << f.t_c << " +- " << f.t_c_stderr;
    // a wrong E(0) held fixed biases the fit: it must not be ignored
    const CoolingFit w = fit_cooling(t, E, 0.0, 1000.0, NAN, 900.0);
    ASSERT_TRUE(w.ok);
    EXPECT_GT(std::fabs(w.t_c - 3.0), 5 * f.t_c_stderr);
    const PowerFit ld = fit_power_law(t, E, 100.0, 1000.0);
    EXPECT_GT(-ld.exponent, 0.95 * beta);
    EXPECT_LT(-ld.exponent, 1.0 * beta);
  }
}

// The clamped model (force max(0, k xi + c xi')): the force vanishes at omega_d t* = pi - 2 atan(b / omega_d)
// with r_n = exp(-b t*): 0.631 for the paper's gamma = 102 (unclamped 0.5985, PHYSICS notes). The run's own kernel
// with the clamp and a small step measures the same r_n and r_s (contact time t* plus the coasting overlap), and
// clamped contacts separate even past critical damping, where the unclamped model has r_n = 0.
TEST(Restitution, ClampedModelIsExact) {
  const auto u = exact_restitution(1e5, 102, 51, 0.5);
  const auto c = exact_restitution(1e5, 102, 51, 0.5, true);
  EXPECT_TRUE(c.clamped);
  EXPECT_NEAR(u.normal, 0.5985, 5e-4);
  EXPECT_NEAR(c.normal, 0.631, 5e-4);
  EXPECT_GT(c.t_coll, u.t_coll * 0.9);
  for (double gamma : {102.0, 400.0, 632.45553203367586, 900.0}) {
    const auto ex = exact_restitution(1e5, gamma, gamma / 2, 0.5, true);
    ContactLaw law = make_contact_law(1.0, 1e5, gamma, gamma / 2, 0.5, true);
    law.set_trapezoidal(2.5e-6);
    const MeasuredRestitution m = measure_restitution(law, 3, 2.5e-6, 4, 4);
    EXPECT_GT(ex.normal, 0.0) << gamma;
    EXPECT_NEAR(m.normal, ex.normal, 2e-3) << gamma;
    EXPECT_NEAR(m.tangential, ex.tangential, 0.01) << gamma;
  }
  // the clamped inverse
  const double g = gamma_for_restitution_clamped(c.effective, 0.5, 1e5, 0.5);
  EXPECT_NEAR(g, 102.0, 1e-9 * 102.0);
}

// Without tangential damping r_s = 1 and the effective restitution cannot go below sqrt(2/3): the inverse refuses
// (NaN) instead of returning a nearly critical gamma, in both models; any r > 0 is reachable with ratio > 0.
TEST(Restitution, UnreachableRestitutionIsRefused) {
  EXPECT_NEAR(restitution_floor(0.0), std::sqrt(2.0 / 3.0), 1e-15);
  EXPECT_EQ(restitution_floor(0.5), 0.0);
  EXPECT_TRUE(std::isnan(gamma_for_restitution(0.5, 0.0, 1e5, 0.5)));
  EXPECT_TRUE(std::isnan(gamma_for_restitution_clamped(0.5, 0.0, 1e5, 0.5)));
  const double g = gamma_for_restitution(0.9, 0.0, 1e5, 0.5);
  EXPECT_NEAR(exact_restitution(1e5, g, 0.0, 0.5).effective, 0.9, 1e-12);
  EXPECT_TRUE(std::isfinite(gamma_for_restitution(0.05, 0.5, 1e5, 0.5)));
}

// Trapezoidal damping removes the first-order restitution bias: at dt = 4e-4 the phase-averaged error is a few
// 1e-4 (about +5e-4) against -0.0066 for the half-step dashpot, and it falls at second order.
TEST(Restitution, TrapezoidalDampingIsSecondOrder) {
  const auto ex = exact_restitution(1e5, 102, 51, 1.0);
  double err[3];
  const double dts[3] = {4e-4, 2e-4, 1e-4};
  for (int q = 0; q < 3; ++q) {
    ContactLaw c = make_contact_law(1.0, 1e5, 102, 51, 1.0, false);
    c.set_trapezoidal(dts[q]);
    err[q] = measure_restitution(c, 3, dts[q], 64, 1).normal - ex.normal;
  }
  EXPECT_LT(std::fabs(err[0]), 0.0015) << err[0];
  const double order = std::log(std::fabs(err[0] / err[2])) / std::log(4.0);
  EXPECT_NEAR(order, 2.0, 0.4) << err[0] << " " << err[1] << " " << err[2];
  // tangential too (paper convention, oblique impacts)
  ContactLaw c = make_contact_law(1.0, 1e5, 102, 51, 0.5, false);
  c.set_trapezoidal(4e-4);
  const auto e5 = exact_restitution(1e5, 102, 51, 0.5);
  const auto m = measure_restitution(c, 3, 4e-4, 32, 4);
  EXPECT_NEAR(m.tangential, e5.tangential, 0.005);
}

TEST(Restitution, TrapezoidalErrorsPrinted) {
  const auto ex = exact_restitution(1e5, 102, 51, 1.0);
  for (double dt : {4e-4, 2e-4, 1e-4}) {
    ContactLaw c = make_contact_law(1.0, 1e5, 102, 51, 1.0, false);
    const double half = measure_restitution(c, 3, dt, 64, 1).normal - ex.normal;
    c.set_trapezoidal(dt);
    const double trap = measure_restitution(c, 3, dt, 64, 1).normal - ex.normal;
    RecordProperty("dt" + std::to_string(dt), std::to_string(half) + " " + std::to_string(trap));
    std::printf("dt %g: half-step error %+.5f, trapezoidal %+.6f\n", dt, half, trap);
    EXPECT_LT(std::fabs(trap), std::fabs(half));
  }
}
