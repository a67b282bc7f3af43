#include "kernels/fit.hpp"

#include <algorithm>
#include <cmath>
#include <utility>

namespace granular {

namespace {

// Solves the 3x3 system A x = b by Gaussian elimination with partial pivoting; false if singular.
bool solve3(double A[3][3], double b[3], double x[3]) {
  int idx[3] = {0, 1, 2};
  double M[3][4];
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) M[i][j] = A[i][j];
    M[i][3] = b[i];
  }
  for (int c = 0; c < 3; ++c) {
    int p = c;
    for (int r = c + 1; r < 3; ++r)
      if (std::fabs(M[r][c]) > std::fabs(M[p][c])) p = r;
    if (std::fabs(M[p][c]) < 1e-300) return false;
    if (p != c)
      for (int j = 0; j < 4; ++j) std::swap(M[p][j], M[c][j]);
    for (int r = c + 1; r < 3; ++r) {
      const double f = M[r][c] / M[c][c];
      for (int j = c; j < 4; ++j) M[r][j] -= f * M[c][j];
    }
  }
  for (int i = 2; i >= 0; --i) {
    double s = M[i][3];
    for (int j = i + 1; j < 3; ++j) s -= M[i][j] * x[j];
    x[i] = s / M[i][i];
  }
  (void)idx;
  return true;
}

bool invert3(const double A[3][3], double inv[3][3]) {
  for (int c = 0; c < 3; ++c) {
    double a[3][3], e[3] = {0, 0, 0}, x[3];
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) a[i][j] = A[i][j];
    e[c] = 1.0;
    if (!solve3(a, e, x)) return false;
    for (int i = 0; i < 3; ++i) inv[i][c] = x[i];
  }
  return true;
}

}  // namespace

CoolingFit fit_cooling(const std::vector<double>& t, const std::vector<double>& E, double t_lo, double t_hi,
                       double fixed_beta, double fixed_E_s) {
  const bool fix = std::isfinite(fixed_beta);
  const bool fix_e = std::isfinite(fixed_E_s) && fixed_E_s > 0;
  CoolingFit f;
  std::vector<double> ts, ys;
  for (std::size_t i = 0; i < t.size() && i < E.size(); ++i)
    if (t[i] >= t_lo && t[i] <= t_hi && E[i] > 0 && std::isfinite(E[i])) {
      ts.push_back(t[i]);
      ys.push_back(std::log(E[i]));
    }
  const int n = static_cast<int>(ts.size());
  f.points = n;
  if (n < 5) return f;
  const double t_s = ts.front();
  f.t_lo = t_s;
  f.t_hi = ts.back();
  // start: beta = 2, t_c from the half-life of E between the window ends
  const double y0 = fix_e ? std::log(fixed_E_s) : ys.front();
  double p[3] = {y0, fix ? fixed_beta : 2.0, std::log(std::max(1e-12, (ts.back() - t_s) / 4.0))};
  {
    const double ratio = std::exp((y0 - ys.back()) / p[1]);  // (1 + T/t_c) for the starting beta
    if (ratio > 1.0 + 1e-9) p[2] = std::log((ts.back() - t_s) / (ratio - 1.0));
  }
  auto residuals = [&](const double q[3], std::vector<double>& r) {
    double ss = 0;
    const double tc = std::exp(q[2]);
    for (int i = 0; i < n; ++i) {
      const double u = (ts[i] - t_s) / tc;
      r[i] = ys[i] - (q[0] - q[1] * std::log1p(u));
      ss += r[i] * r[i];
    }
    return ss;
  };
  std::vector<double> r(n);
  double ss = residuals(p, r);
  double lambda = 1e-3;
  double JTJ[3][3];
  for (int it = 0; it < 200; ++it) {
    double g[3] = {0, 0, 0};
    for (auto& row : JTJ)
      for (double& v : row) v = 0;
    const double tc = std::exp(p[2]);
    for (int i = 0; i < n; ++i) {
      const double u = (ts[i] - t_s) / tc;
      // d model / d (lnE_s, beta, ln t_c); a fixed parameter has no column
      const double J[3] = {fix_e ? 0.0 : 1.0, fix ? 0.0 : -std::log1p(u), p[1] * u / (1.0 + u)};
      for (int a = 0; a < 3; ++a) {
        g[a] += J[a] * r[i];
        for (int b = 0; b < 3; ++b) JTJ[a][b] += J[a] * J[b];
      }
    }
    if (fix) JTJ[1][1] = 1.0;  // decouples the held parameter: its step is 0, the other covariances unchanged
    if (fix_e) JTJ[0][0] = 1.0;
    bool improved = false;
    for (int tries = 0; tries < 20 && !improved; ++tries) {
      double A[3][3], step[3], gg[3] = {g[0], g[1], g[2]};
      for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) A[a][b] = JTJ[a][b] + (a == b ? lambda * (JTJ[a][a] + 1e-12) : 0.0);
      if (!solve3(A, gg, step)) {
        lambda *= 10;
        continue;
      }
      double q[3] = {p[0] + step[0], p[1] + step[1], p[2] + step[2]};
      std::vector<double> rq(n);
      const double sq = residuals(q, rq);
      if (std::isfinite(sq) && sq <= ss) {
        const double rel = (ss - sq) / (ss + 1e-300);
        for (int a = 0; a < 3; ++a) p[a] = q[a];
        r.swap(rq);
        ss = sq;
        lambda = std::max(lambda / 10, 1e-12);
        improved = true;
        if (rel < 1e-14) it = 1000;
      } else {
        lambda *= 10;
      }
    }
    if (!improved) break;
  }
  double cov[3][3];
  if (!invert3(JTJ, cov)) return f;
  const int free_params = 3 - (fix ? 1 : 0) - (fix_e ? 1 : 0);
  const double s2 = n > free_params ? ss / (n - free_params) : 0.0;
  f.ok = true;
  f.E_s = std::exp(p[0]);
  f.beta = p[1];
  f.t_c = std::exp(p[2]);
  f.beta_stderr = fix ? 0.0 : std::sqrt(std::max(0.0, s2 * cov[1][1]));
  f.t_c_stderr = f.t_c * std::sqrt(std::max(0.0, s2 * cov[2][2]));
  f.rms_log_residual = std::sqrt(ss / n);
  return f;
}

}  // namespace granular
