// The FFTW-MPI power spectrum (comm/fft_grid.hpp) against fields with known spectra, on any number of ranks.
#include <gtest/gtest.h>
#include <mpi.h>

#include <cmath>
#include <random>

#include "app/analysis.hpp"
#include "comm/fft_grid.hpp"
#include "kernels/density.hpp"

using namespace granular;

namespace {

// Fills the owned slab with f(ix, iy, iz) (iz = 0 in 2D).
template <class F>
std::vector<double> fill(const comm::FftGrid& grid, F f) {
  std::vector<double> s(grid.local_cells());
  const int g = grid.g(), ny = grid.dim() == 3 ? g : 1, nz = grid.dim() == 3 ? g : g;
  std::size_t c = 0;
  for (std::ptrdiff_t i = grid.x0(); i < grid.x0() + grid.nx(); ++i)
    for (int j = 0; j < ny; ++j)
      for (int l = 0; l < nz; ++l, ++c)
        s[c] = grid.dim() == 3 ? f(static_cast<int>(i), j, l) : f(static_cast<int>(i), l, 0);
  return s;
}

double mean_square(const comm::FftGrid& grid, const std::vector<double>& s) {
  double loc = 0, tot = 0;
  for (double x : s) loc += x * x;
  MPI_Allreduce(&loc, &tot, 1, MPI_DOUBLE, MPI_SUM, MPI_COMM_WORLD);
  return tot / std::pow(static_cast<double>(grid.g()), grid.dim());
}

// Wave vectors (full k-space, k != 0) per shell, counted by brute force.
std::vector<double> modes_per_shell(int dim, int g) {
  std::vector<double> m(density::spectrum_shells(dim, g), 0.0);
  const int nz = dim == 3 ? g : 1;
  for (int i = 0; i < g; ++i)
    for (int j = 0; j < g; ++j)
      for (int l = 0; l < nz; ++l) {
        double kx = density::wavenumber(i, g), ky = density::wavenumber(j, g), kz = dim == 3 ? density::wavenumber(l, g) : 0;
        double k = std::sqrt(kx * kx + ky * ky + kz * kz);
        if (k > 0) m[density::shell_of(k)] += 1;
      }
  return m;
}

}  // namespace

// A cosine of amplitude A puts A^2/2 in its shell and nothing (1e-24, round-off) elsewhere; a Nyquist-plane
// cosine is a single real mode and puts A^2 there. Even and odd grids, 2D and 3D, wave vectors along each axis
// (the r2c's halved axis included) and oblique.
TEST(Spectrum, SingleCosineMode) {
  struct Case {
    int dim, g, m[3];
    double A;
    int shell;
    double expect;
  };
  const double pi = std::acos(-1.0);
  for (const Case& c : {Case{3, 16, {3, 0, 0}, 0.7, 3, 0.245}, Case{3, 16, {0, 2, 0}, 0.7, 2, 0.245},
                        Case{3, 16, {0, 0, 5}, 0.7, 5, 0.245}, Case{3, 16, {1, 2, 2}, 1.3, 3, 0.845},
                        Case{3, 16, {0, 0, 8}, 0.5, 8, 0.25}, Case{3, 15, {0, 4, 7}, 0.9, 8, 0.405},
                        Case{2, 32, {0, 6, 0}, 0.4, 6, 0.08}, Case{2, 32, {5, 0, 0}, 0.4, 5, 0.08}}) {
    comm::FftGrid grid(MPI_COMM_WORLD, c.dim, c.g, true);
    auto s = fill(grid, [&](int i, int j, int l) {
      return c.A * std::cos(2 * pi * (c.m[0] * i + c.m[1] * j + c.m[2] * l) / c.g);
    });
    auto E = grid.spectrum(s.data());
    ASSERT_EQ(static_cast<int>(E.size()), density::spectrum_shells(c.dim, c.g));
    for (std::size_t K = 0; K < E.size(); ++K) {
      if (static_cast<int>(K) == c.shell)
        EXPECT_NEAR(E[K], c.expect, 1e-12) << c.dim << "D g=" << c.g << " m=" << c.m[0] << c.m[1] << c.m[2];
      else
        EXPECT_LT(E[K], 1e-24) << "K=" << K << " " << c.dim << "D g=" << c.g;
    }
  }
}

// Parseval: sum_K E(K) = <f^2> to round-off for a random field (random by global cell, so the same on any rank
// count), on even and odd grids.
TEST(Spectrum, ParsevalRandomField) {
  for (auto [dim, g] : {std::pair{3, 16}, std::pair{3, 9}, std::pair{2, 30}}) {
    comm::FftGrid grid(MPI_COMM_WORLD, dim, g, true);
    auto s = fill(grid, [&](int i, int j, int l) {
      std::mt19937_64 r(1000003ull * i + 1009ull * j + l);
      return std::uniform_real_distribution<double>(-1, 3)(r);
    });
    auto E = grid.spectrum(s.data());
    double sum = 0;
    for (double e : E) sum += e;
    EXPECT_NEAR(sum, mean_square(grid, s), 1e-12 * mean_square(grid, s)) << dim << "D g=" << g;
  }
}

// lambda = sum E / sum K E of two cosines (amplitudes 0.6 at K = 2 and 0.3 at K = 5, along different axes):
// E(2) = 0.18, E(5) = 0.045, lambda = 0.225 / 0.585, K_max = 2.
TEST(Spectrum, ClusterSizeOfKnownField) {
  const double pi = std::acos(-1.0);
  comm::FftGrid grid(MPI_COMM_WORLD, 3, 16, true);
  auto s = fill(grid, [&](int i, int j, int) { return 0.6 * std::cos(2 * pi * 2 * i / 16) + 0.3 * std::sin(2 * pi * 5 * j / 16); });
  auto E = grid.spectrum(s.data());
  EXPECT_NEAR(density::mean_cluster_size(E), 0.225 / 0.585, 1e-12);
  EXPECT_EQ(density::peak_wavenumber(E), 2.0);
}

// The same cosine made by particles: each cell gets round(100 (1 + A cos(2 pi 2 x / L))) particles placed at random
// inside it, spread over the ranks without regard to FFTW's slabs. Rounding perturbs rho by at most 0.005 per
// cell, so E(2) = A^2 / 2 within 2e-3 and every other shell < 2.5e-5.
TEST(Spectrum, CosineFromParticles) {
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  const int g = 16;
  const double L = 20, A = 0.5, h = L / g, pi = std::acos(-1.0);
  std::vector<double> xs[3], vs[3];
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(0, 1);
  std::size_t count = 0;
  for (int i = 0; i < g; ++i)
    for (int j = 0; j < g; ++j)
      for (int l = 0; l < g; ++l) {
        int n = static_cast<int>(std::lround(100 * (1 + A * std::cos(2 * pi * 2 * i / g))));
        for (int p = 0; p < n; ++p, ++count) {
          double x = (i + u(rng)) * h, y = (j + u(rng)) * h, z = (l + u(rng)) * h;
          if (static_cast<int>(count % 7) % size != rank) continue;  // uneven, interleaved ownership
          xs[0].push_back(x);
          xs[1].push_back(y);
          xs[2].push_back(z);
          for (int k = 0; k < 3; ++k) vs[k].push_back(0.0);
        }
      }
  AnalysisConfig cfg;
  cfg.L = L;
  cfg.grid = g;
  cfg.fractal = false;
  Analyzer an(MPI_COMM_WORLD, cfg);
  const double* x[3] = {xs[0].data(), xs[1].data(), xs[2].data()};
  const double* v[3] = {vs[0].data(), vs[1].data(), vs[2].data()};
  Frame f = an.measure(x, v, xs[0].size(), 0, 0, 0);
  ASSERT_EQ(f.spectrum.size(), static_cast<std::size_t>(density::spectrum_shells(3, g)));
  EXPECT_NEAR(f.spectrum[2], A * A / 2, 2e-3);
  for (std::size_t K = 0; K < f.spectrum.size(); ++K)
    if (K != 2) {
      EXPECT_LT(f.spectrum[K], 2.5e-5) << K;
    }
  double sum = 0;
  for (double e : f.spectrum) sum += e;
  EXPECT_NEAR(sum, f.drho2, 1e-12 * f.drho2);
  EXPECT_EQ(f.K_max, 2.0);
}

// Poisson (uniform, fixed N) particles: for k != 0, E|rho_hat(k)|^2 / M^2 = 1/N per wave vector (multinomial
// counts: Var(delta_c) - Cov(delta_c, delta_c') = 1/nbar, times M cells, over M^2), so E(K) = modes(K) / N: a flat
// spectrum per mode, level 1/(nbar M). Each conjugate pair is one exponential variate, so a shell of m modes has a
// relative standard deviation sqrt(2/m): every shell with m >= 30 within 5 sigma, and the total (M - 1)/N within
// 5 sigma of its M/2 pairs.
TEST(Spectrum, PoissonParticlesGiveFlatSpectrum) {
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  const int g = 16;
  const double L = 50;
  const std::size_t N = 200000;
  std::mt19937_64 rng(2024);
  std::uniform_real_distribution<double> u(0, L);
  std::vector<double> xs[3], vs[3];
  for (std::size_t p = 0; p < N; ++p) {
    double a = u(rng), b = u(rng), c = u(rng);
    // rank r owns an uneven x-range: [L r^2/size^2, L (r+1)^2/size^2)
    int owner = std::min(size - 1, static_cast<int>(std::sqrt(a / L) * size));
    if (owner != rank) continue;
    xs[0].push_back(a);
    xs[1].push_back(b);
    xs[2].push_back(c);
    for (int k = 0; k < 3; ++k) vs[k].push_back(1.0);
  }
  AnalysisConfig cfg;
  cfg.L = L;
  cfg.grid = g;
  cfg.fractal = false;
  cfg.pdf = false;
  Analyzer an(MPI_COMM_WORLD, cfg);
  const double* x[3] = {xs[0].data(), xs[1].data(), xs[2].data()};
  const double* v[3] = {vs[0].data(), vs[1].data(), vs[2].data()};
  Frame f = an.measure(x, v, xs[0].size(), 0, 0, 1.5 * N);
  auto modes = modes_per_shell(3, g);
  int tested = 0;
  for (std::size_t K = 1; K < f.spectrum.size(); ++K) {
    if (modes[K] < 30) continue;
    double expect = modes[K] / N, sigma = expect * std::sqrt(2 / modes[K]);
    EXPECT_NEAR(f.spectrum[K], expect, 5 * sigma) << "K=" << K << " modes " << modes[K];
    ++tested;
  }
  EXPECT_GE(tested, 10);
  const double M = std::pow(g, 3);
  EXPECT_NEAR(f.drho2, (M - 1) / N, 5 * (M - 1) / N * std::sqrt(2 / M));
  EXPECT_NEAR(f.E_f, 0, 1e-9 * N);  // every particle moves with the same velocity: all kinetic energy is mean flow
}
