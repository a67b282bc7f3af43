// The pure analysis kernels (kernels/density.hpp, kernels/boxcount.hpp) against cases with known answers.
#include <gtest/gtest.h>

#include <cmath>
#include <numeric>
#include <random>

#include "kernels/boxcount.hpp"
#include "kernels/density.hpp"

using namespace granular;

namespace {

std::vector<double> logspace(double a, double b, int n) {
  std::vector<double> t(n);
  for (int i = 0; i < n; ++i) t[i] = a * std::pow(b / a, static_cast<double>(i) / (n - 1));
  return t;
}

}  // namespace

// --- power-law fit --------------------------------------------------------------------------------------------

TEST(PowerFit, ExactLawIsRecoveredExactly) {
  auto t = logspace(0.1, 1000, 30);
  std::vector<double> y;
  for (double ti : t) y.push_back(2.5 * std::pow(ti, -1.4));
  PowerFit f = fit_power_law(t, y, 0, INFINITY);
  EXPECT_EQ(f.points, 30);
  EXPECT_NEAR(f.exponent, -1.4, 1e-12);
  EXPECT_NEAR(f.prefactor, 2.5, 1e-11);
  EXPECT_LT(f.exponent_stderr, 1e-12);
  EXPECT_DOUBLE_EQ(f.t_lo, t.front());
  EXPECT_DOUBLE_EQ(f.t_hi, t.back());
}

TEST(PowerFit, WindowAndInvalidPointsAreExcluded) {
  auto t = logspace(1, 100, 21);
  std::vector<double> y;
  for (double ti : t) y.push_back(ti < 10 ? 1.0 : std::pow(ti, 0.55));  // flat before 10, power law after
  y[20] = -1;                                                             // not loggable: skipped
  PowerFit f = fit_power_law(t, y, 10, 100);
  EXPECT_EQ(f.points, 10);  // t = 10 .. 63.1 (t[10..19])
  EXPECT_NEAR(f.exponent, 0.55, 1e-12);
  EXPECT_NEAR(f.t_lo, 10, 1e-12);
  EXPECT_TRUE(std::isnan(fit_power_law({1}, {1}, 0, 10).exponent));
  EXPECT_TRUE(std::isnan(fit_power_law({1, 2}, {1, 2}, 0, 10).exponent_stderr));  // 2 points: no error bar
}

// Lognormal noise of 5% on 40 points: the estimate lies within 3 standard errors of the truth for each exponent,
// and over 200 seeds the 2-sigma interval covers the truth about 95% of the time (t distribution with 38 degrees
// of freedom: 94.8%; the bounds are 3 binomial sigmas of 200 trials).
TEST(PowerFit, NoisyLawsErrorBarCoversTruth) {
  auto t = logspace(1, 1e3, 40);
  std::mt19937_64 rng(12345);
  std::normal_distribution<double> noise(0, 0.05);
  for (double truth : {-2.0, -1.2, 0.13, 0.55}) {
    std::vector<double> y;
    for (double ti : t) y.push_back(0.7 * std::pow(ti, truth) * std::exp(noise(rng)));
    PowerFit f = fit_power_law(t, y, 0, INFINITY);
    EXPECT_LT(std::fabs(f.exponent - truth), 3 * f.exponent_stderr) << truth;
    EXPECT_GT(f.exponent_stderr, 0.002);  // about 0.05 / sqrt(Sxx) = 0.004
    EXPECT_LT(f.exponent_stderr, 0.01);
  }
  int covered = 0;
  const int trials = 200;
  for (int s = 0; s < trials; ++s) {
    std::vector<double> y;
    for (double ti : t) y.push_back(std::pow(ti, -1.5) * std::exp(noise(rng)));
    PowerFit f = fit_power_law(t, y, 0, INFINITY);
    covered += std::fabs(f.exponent + 1.5) < 2 * f.exponent_stderr;
  }
  EXPECT_GE(covered, 180);
  EXPECT_LE(covered, 199);
}

// --- binning ----------------------------------------------------------------------------------------------------

TEST(Deposit, NearestGridPointCountsAndMomenta) {
  density::Grid grid{3, 4, 8.0};  // cells of side 2
  std::vector<double> x0{0.1, 7.99, 8.0, 3.0, -0.5}, x1{0.1, 0.1, 1.0, 5.0, 0.0}, x2{0.1, 7.0, 1.9, 2.0, 0.0};
  std::vector<double> v0{1, 2, 3, 4, 5}, v1{0, 0, 0, 0, 0}, v2{-1, -1, -1, -1, -1};
  const double* x[3] = {x0.data(), x1.data(), x2.data()};
  const double* v[3] = {v0.data(), v1.data(), v2.data()};
  std::vector<int> planes;
  density::touched_planes(grid, false, x0.data(), 5, planes);
  ASSERT_EQ(planes, (std::vector<int>{0, 1, 3}));  // x = 8.0 wraps to plane 0, -0.5 to plane 3
  std::vector<int> slot(4, -1);
  for (std::size_t s = 0; s < planes.size(); ++s) slot[planes[s]] = static_cast<int>(s);
  std::vector<double> buf(planes.size() * grid.plane() * 4, 0.0);
  density::deposit(grid, false, x, v, 5, slot.data(), 4, buf.data());
  auto cell = [&](int ix, int iy, int iz) { return &buf[(slot[ix] * grid.plane() + iy * 4 + iz) * 4]; };
  EXPECT_EQ(cell(0, 0, 0)[0], 2.0);  // particles 0 and 2 (x = 8 wraps)
  EXPECT_EQ(cell(0, 0, 0)[1], 4.0);
  EXPECT_EQ(cell(3, 0, 3)[0], 1.0);
  EXPECT_EQ(cell(1, 2, 1)[0], 1.0);
  EXPECT_EQ(cell(3, 0, 0)[0], 1.0);  // -0.5 wraps to the last plane
  EXPECT_EQ(cell(3, 0, 0)[3], -1.0);
  EXPECT_EQ(std::accumulate(buf.begin(), buf.end(), 0.0), 5.0 + 15.0 - 5.0);
}

TEST(Deposit, CloudInCellConservesWeightAndMomentum) {
  density::Grid grid{3, 8, 10.0};
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(0, 10.0);
  const std::size_t n = 500;
  std::vector<double> xs[3], vs[3];
  for (int k = 0; k < 3; ++k)
    for (std::size_t i = 0; i < n; ++i) {
      xs[k].push_back(u(rng));
      vs[k].push_back(u(rng) - 5);
    }
  const double* x[3] = {xs[0].data(), xs[1].data(), xs[2].data()};
  const double* v[3] = {vs[0].data(), vs[1].data(), vs[2].data()};
  std::vector<int> planes;
  density::touched_planes(grid, true, x[0], n, planes);
  std::vector<int> slot(8, -1);
  for (std::size_t s = 0; s < planes.size(); ++s) slot[planes[s]] = static_cast<int>(s);
  std::vector<double> buf(planes.size() * grid.plane() * 4, 0.0);
  density::deposit(grid, true, x, v, n, slot.data(), 4, buf.data());
  double w = 0, p[3] = {0, 0, 0}, pref[3] = {0, 0, 0};
  for (std::size_t c = 0; c < buf.size() / 4; ++c) {
    w += buf[4 * c];
    for (int k = 0; k < 3; ++k) p[k] += buf[4 * c + 1 + k];
  }
  for (int k = 0; k < 3; ++k)
    for (std::size_t i = 0; i < n; ++i) pref[k] += vs[k][i];
  EXPECT_NEAR(w, static_cast<double>(n), 1e-10);
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(p[k], pref[k], 1e-9);

  // a particle at a cell centre puts all its weight there, and touches only its own plane
  const double cx = 4.5 * 1.25, cy = 1.5 * 1.25, cz = 5.5 * 1.25;  // centre of cell (4, 1, 5), side 1.25
  const double* xc[3] = {&cx, &cy, &cz};
  density::touched_planes(grid, true, &cx, 1, planes);
  ASSERT_EQ(planes, std::vector<int>{4});
  std::fill(slot.begin(), slot.end(), -1);
  slot[4] = 0;
  std::vector<double> one(grid.plane(), 0.0);
  density::deposit(grid, true, xc, nullptr, 1, slot.data(), 1, one.data());
  EXPECT_NEAR(one[1 * 8 + 5], 1.0, 1e-12);
}

// --- PDF ----------------------------------------------------------------------------------------------------------

// Samples of an exponential distribution of rate 2: the histogram integrates to 1 and its tail slope is -2 (5%:
// the weighted fit over ~25 populated bins of 1e5 samples has a relative error of about 1%).
TEST(Pdf, ExponentialTailSlope) {
  std::mt19937_64 rng(99);
  std::exponential_distribution<double> e(2.0);
  std::vector<double> s(100000);
  double mx = 0;
  for (auto& x : s) mx = std::max(mx, x = e(rng));
  const int bins = 60;
  const double hi = std::nextafter(mx, INFINITY);
  std::vector<std::int64_t> counts(bins, 0);
  density::histogram(s.data(), s.size(), hi, bins, counts.data());
  std::vector<double> edges(bins + 1);
  for (int b = 0; b <= bins; ++b) edges[b] = hi * b / bins;
  double integral = 0;
  for (int b = 0; b < bins; ++b) integral += counts[b] / static_cast<double>(s.size()) / (hi / bins) * (hi / bins);
  EXPECT_NEAR(integral, 1.0, 1e-12);
  double slope = density::exp_tail_slope(edges, counts, 0.5);
  EXPECT_NEAR(slope, -2.0, 0.1);
  EXPECT_TRUE(std::isnan(density::exp_tail_slope(edges, counts, 1e9)));
}

// --- spectrum helpers ---------------------------------------------------------------------------------------------

TEST(Spectrum, ShellsAndWavenumbers) {
  EXPECT_EQ(density::shell_of(0.0), 0);
  EXPECT_EQ(density::shell_of(0.5), 0);  // K - 1/2 < |k| <= K + 1/2
  EXPECT_EQ(density::shell_of(0.51), 1);
  EXPECT_EQ(density::shell_of(std::sqrt(2.0)), 1);
  EXPECT_EQ(density::shell_of(std::sqrt(3.0)), 2);
  EXPECT_EQ(density::spectrum_shells(3, 16), density::shell_of(std::sqrt(3.0) * 8) + 1);
  EXPECT_EQ(density::wavenumber(8, 16), 8);
  EXPECT_EQ(density::wavenumber(9, 16), -7);
  EXPECT_EQ(density::wavenumber(7, 15), 7);
  EXPECT_EQ(density::wavenumber(8, 15), -7);
  std::vector<double> E{0, 1, 3, 1};
  EXPECT_DOUBLE_EQ(density::mean_cluster_size(E), 5.0 / (1 + 6 + 3));
  EXPECT_EQ(density::peak_wavenumber(E), 2.0);
}

// --- box counting -------------------------------------------------------------------------------------------------

namespace {

// Menger sponge (keep = at most one of the three base-3 digits is 1) and Cantor dust (no digit is 1) at level k.
bool menger(int i, int j, int l) {
  for (; i || j || l; i /= 3, j /= 3, l /= 3) {
    int ones = (i % 3 == 1) + (j % 3 == 1) + (l % 3 == 1);
    if (ones >= 2) return false;
  }
  return true;
}
bool cantor(int i) {
  for (; i; i /= 3)
    if (i % 3 == 1) return false;
  return true;
}

template <class F>
std::vector<std::uint8_t> make3(int g, F keep) {
  std::vector<std::uint8_t> occ(static_cast<std::size_t>(g) * g * g);
  for (int i = 0; i < g; ++i)
    for (int j = 0; j < g; ++j)
      for (int l = 0; l < g; ++l) occ[(static_cast<std::size_t>(i) * g + j) * g + l] = keep(i, j, l);
  return occ;
}

}  // namespace

TEST(BoxCount, Sizes) {
  EXPECT_EQ(boxcount::box_sizes(32), (std::vector<int>{1, 2, 4, 8}));
  EXPECT_EQ(boxcount::box_sizes(81), (std::vector<int>{1, 3, 9}));
  EXPECT_EQ(boxcount::box_sizes(20), (std::vector<int>{1, 2, 4, 5}));  // divisors up to g/4
  EXPECT_EQ(boxcount::box_sizes(48), (std::vector<int>{1, 2, 3, 4, 6, 8, 12}));
  EXPECT_EQ(boxcount::box_sizes(50), (std::vector<int>{1, 2, 5, 10}));
  EXPECT_EQ(boxcount::box_sizes(49), (std::vector<int>{1, 2, 4, 8}));  // 1, 7 only: powers of 2, partial boxes
}

// The fractal grid's sizes (48^3, 50^3: the paper's Fig. 2 resolution) count whole boxes over >= 4 sizes: a plane
// has D = 2, a line D = 1, the full cube D = 3, exactly (every box holds the same share of the set).
TEST(BoxCount, PlaneAndLineOverAtLeastFourSizes) {
  const double L = 384;
  for (int g : {48, 50}) {
    auto line = make3(g, [](int, int j, int l) { return j == 7 && l == 11; });
    auto plane = make3(g, [](int i, int, int) { return i == 13; });
    auto cube = make3(g, [](int, int, int) { return true; });
    const PowerFit fl = boxcount::box_dimension(3, g, L, line.data());
    const PowerFit fp = boxcount::box_dimension(3, g, L, plane.data());
    const PowerFit fc = boxcount::box_dimension(3, g, L, cube.data());
    EXPECT_GE(fp.points, 4) << g;
    EXPECT_NEAR(fl.exponent, 1.0, 1e-12) << g;
    EXPECT_NEAR(fp.exponent, 2.0, 1e-12) << g;
    EXPECT_NEAR(fc.exponent, 3.0, 1e-12) << g;
    EXPECT_NEAR(fp.exponent_stderr, 0.0, 1e-9) << g;
    EXPECT_NEAR(fp.t_lo, L / g, 1e-9) << g;
    EXPECT_NEAR(fp.t_hi, boxcount::box_sizes(g).back() * L / g, 1e-9) << g;
  }
}

// Known sets, 0.05 tolerance (exact sets on 3^4 and 2^6 grids give the exact dimension; the diagonal line only
// approximately, through partial boxes).
TEST(BoxCount, KnownSets3D) {
  const double L = 10;
  for (int g : {64, 81}) {
    auto line = make3(g, [](int, int j, int l) { return j == 3 && l == 5; });
    auto diag = make3(g, [](int i, int j, int l) { return i == j && j == l; });
    auto plane = make3(g, [](int, int j, int) { return j == 2; });
    auto cube = make3(g, [](int, int, int) { return true; });
    EXPECT_NEAR(boxcount::box_dimension(3, g, L, line.data()).exponent, 1.0, 0.05) << g;
    EXPECT_NEAR(boxcount::box_dimension(3, g, L, diag.data()).exponent, 1.0, 0.05) << g;
    EXPECT_NEAR(boxcount::box_dimension(3, g, L, plane.data()).exponent, 2.0, 0.05) << g;
    PowerFit c = boxcount::box_dimension(3, g, L, cube.data());
    EXPECT_NEAR(c.exponent, 3.0, 0.05) << g;
    EXPECT_NEAR(c.t_lo, L / g, 1e-12);
  }
  auto sponge = make3(81, menger);
  PowerFit m = boxcount::box_dimension(3, 81, L, sponge.data());
  EXPECT_NEAR(m.exponent, std::log(20.0) / std::log(3.0), 0.05);
  EXPECT_EQ(m.points, 3);
  EXPECT_NEAR(m.t_hi, 9 * L / 81, 1e-12);
  auto dust = make3(81, [](int i, int j, int l) { return cantor(i) && cantor(j) && cantor(l); });
  EXPECT_NEAR(boxcount::box_dimension(3, 81, L, dust.data()).exponent, std::log(8.0) / std::log(3.0), 0.05);
  EXPECT_EQ(boxcount::count_boxes(3, 81, 3, dust.data()), 8 * 8 * 8);  // 8 of the 27 boxes per axis
}

TEST(BoxCount, KnownSets2D) {
  const int g = 81;
  std::vector<std::uint8_t> carpet(g * g), line(g * g);
  for (int i = 0; i < g; ++i)
    for (int j = 0; j < g; ++j) {
      carpet[i * g + j] = menger(i, j, 0);
      line[i * g + j] = i == 40;
    }
  EXPECT_NEAR(boxcount::box_dimension(2, g, 1.0, carpet.data()).exponent, std::log(8.0) / std::log(3.0), 0.05);
  EXPECT_NEAR(boxcount::box_dimension(2, g, 1.0, line.data()).exponent, 1.0, 0.05);
}

// coarsen() on a slab that does not start on a box boundary marks exactly the boxes its cells fall in.
TEST(BoxCount, CoarsenPartialSlab) {
  const int g = 8, s = 4;
  std::vector<std::uint8_t> fine(3 * g * g, 0);  // planes 3, 4, 5
  fine[(0 * g + 1) * g + 7] = 1;                 // plane 3 -> box plane 0
  fine[(2 * g + 6) * g + 0] = 1;                 // plane 5 -> box plane 1
  std::vector<double> coarse(2 * 2 * 2, 0.0);
  boxcount::coarsen(3, g, s, 3, 3, fine.data(), coarse.data());
  EXPECT_EQ(coarse, (std::vector<double>{0, 1, 0, 0, 0, 0, 1, 0}));
}
