#include "kernels/density.hpp"

#include <algorithm>
#include <limits>

namespace granular {

PowerFit fit_power_law(const std::vector<double>& t, const std::vector<double>& y, double t_lo, double t_hi) {
  PowerFit f;
  std::vector<double> lx, ly;
  const std::size_t n = std::min(t.size(), y.size());
  for (std::size_t i = 0; i < n; ++i) {
    if (!(t[i] >= t_lo && t[i] <= t_hi && t[i] > 0 && y[i] > 0 && std::isfinite(t[i]) && std::isfinite(y[i])))
      continue;
    lx.push_back(std::log(t[i]));
    ly.push_back(std::log(y[i]));
    f.t_lo = std::isnan(f.t_lo) ? t[i] : std::min(f.t_lo, t[i]);
    f.t_hi = std::isnan(f.t_hi) ? t[i] : std::max(f.t_hi, t[i]);
  }
  f.points = static_cast<int>(lx.size());
  if (f.points < 2) return f;
  // centred sums: better conditioned than the raw normal equations
  double mx = 0, my = 0;
  for (std::size_t i = 0; i < lx.size(); ++i) {
    mx += lx[i];
    my += ly[i];
  }
  mx /= f.points;
  my /= f.points;
  double sxx = 0, sxy = 0;
  for (std::size_t i = 0; i < lx.size(); ++i) {
    sxx += (lx[i] - mx) * (lx[i] - mx);
    sxy += (lx[i] - mx) * (ly[i] - my);
  }
  if (!(sxx > 0)) return f;  // all t equal: no slope
  f.exponent = sxy / sxx;
  f.prefactor = std::exp(my - f.exponent * mx);
  if (f.points >= 3) {
    double ssr = 0;
    for (std::size_t i = 0; i < lx.size(); ++i) {
      double r = ly[i] - my - f.exponent * (lx[i] - mx);
      ssr += r * r;
    }
    f.exponent_stderr = std::sqrt(ssr / (f.points - 2) / sxx);
  }
  return f;
}

namespace density {

int cell_of(double x, const Grid& grid) {
  long i = static_cast<long>(std::floor(x * grid.g / grid.L));
  i %= grid.g;
  if (i < 0) i += grid.g;
  return static_cast<int>(i);
}

namespace {
// Cloud-in-cell along one axis: the lower of the two cells (wrapped) and the weight of the upper one.
inline void cic_axis(double x, const Grid& grid, int& lo, double& fhi) {
  double u = x * grid.g / grid.L - 0.5;
  double fl = std::floor(u);
  fhi = u - fl;
  long i = static_cast<long>(fl) % grid.g;
  if (i < 0) i += grid.g;
  lo = static_cast<int>(i);
}
}  // namespace

void touched_planes(const Grid& grid, bool cic, const double* x0, std::size_t n, std::vector<int>& planes) {
  std::vector<char> hit(static_cast<std::size_t>(grid.g), 0);
  for (std::size_t i = 0; i < n; ++i) {
    if (cic) {
      int lo;
      double f;
      cic_axis(x0[i], grid, lo, f);
      hit[lo] = 1;
      if (f != 0) hit[(lo + 1) % grid.g] = 1;  // deposit() skips zero weights too
    } else {
      hit[cell_of(x0[i], grid)] = 1;
    }
  }
  planes.clear();
  for (int p = 0; p < grid.g; ++p)
    if (hit[p]) planes.push_back(p);
}

namespace {
// deposit() and deposit_fixed(): Acc(c, w) adds the value w to the accumulator c.
template <class T, class Acc>
void deposit_with(const Grid& grid, bool cic, const double* const* x, const double* const* v, std::size_t n,
                  const int* slot_of_plane, int fields, T* buf, Acc acc) {
  const int d = grid.dim, g = grid.g;
  const std::size_t plane = grid.plane();
  // stride of axis k in the cell index (x's stride is the plane block, resolved through slot_of_plane)
  const std::size_t stride[3] = {0, d == 3 ? static_cast<std::size_t>(g) : 1, 1};
  auto add = [&](int ix, std::size_t rest, double w, std::size_t i) {
    T* c = buf + (static_cast<std::size_t>(slot_of_plane[ix]) * plane + rest) * fields;
    acc(c[0], w);
    if (v)
      for (int k = 0; k < d; ++k) acc(c[1 + k], w * v[k][i]);
  };
  for (std::size_t i = 0; i < n; ++i) {
    if (!cic) {
      std::size_t rest = 0;
      for (int k = 1; k < d; ++k) rest += stride[k] * cell_of(x[k][i], grid);
      add(cell_of(x[0][i], grid), rest, 1.0, i);
      continue;
    }
    int lo[3] = {0, 0, 0};
    double f[3] = {0, 0, 0};
    for (int k = 0; k < d; ++k) cic_axis(x[k][i], grid, lo[k], f[k]);
    for (int corner = 0; corner < (1 << d); ++corner) {
      double w = 1;
      int idx[3] = {0, 0, 0};
      for (int k = 0; k < d; ++k) {
        bool up = (corner >> k) & 1;
        w *= up ? f[k] : 1 - f[k];
        idx[k] = up ? (lo[k] + 1) % g : lo[k];
      }
      if (w == 0) continue;  // keeps the touched set exact for particles on a cell centre
      std::size_t rest = 0;
      for (int k = 1; k < d; ++k) rest += stride[k] * idx[k];
      add(idx[0], rest, w, i);
    }
  }
}
}  // namespace

void deposit(const Grid& grid, bool cic, const double* const* x, const double* const* v, std::size_t n,
             const int* slot_of_plane, int fields, double* buf) {
  deposit_with(grid, cic, x, v, n, slot_of_plane, fields, buf, [](double& c, double w) { c += w; });
}

bool deposit_fixed(const Grid& grid, bool cic, const double* const* x, const double* const* v, std::size_t n,
                   const int* slot_of_plane, int fields, fixed::int128* buf) {
  bool bad = false;
  deposit_with(grid, cic, x, v, n, slot_of_plane, fields, buf,
               [&](fixed::int128& c, double w) { c += fixed::from_double(w, bad); });
  return !bad;
}

void histogram(const double* values, std::size_t n, double hi, int bins, std::int64_t* counts) {
  if (!(hi > 0) || bins <= 0) return;
  const double scale = bins / hi;
  for (std::size_t i = 0; i < n; ++i) {
    double u = values[i] * scale;
    if (!(u >= 0) || !(u < bins)) continue;
    counts[std::min(static_cast<int>(u), bins - 1)] += 1;
  }
}

double exp_tail_slope(const std::vector<double>& edges, const std::vector<std::int64_t>& counts, double from) {
  double sw = 0, sx = 0, sy = 0;
  std::vector<double> xs, ys, ws;
  for (std::size_t b = 0; b < counts.size() && b + 1 < edges.size(); ++b) {
    double c = 0.5 * (edges[b] + edges[b + 1]);
    if (c < from || counts[b] <= 0) continue;
    double w = static_cast<double>(counts[b]), y = std::log(w);
    xs.push_back(c);
    ys.push_back(y);
    ws.push_back(w);
    sw += w;
    sx += w * c;
    sy += w * y;
  }
  if (xs.size() < 3) return NAN;
  double mx = sx / sw, my = sy / sw, sxx = 0, sxy = 0;
  for (std::size_t i = 0; i < xs.size(); ++i) {
    sxx += ws[i] * (xs[i] - mx) * (xs[i] - mx);
    sxy += ws[i] * (xs[i] - mx) * (ys[i] - my);
  }
  return sxx > 0 ? sxy / sxx : NAN;
}

int spectrum_shells(int dim, int g) {
  // the largest |k| has every component at the Nyquist index g/2 (floor for odd g)
  double kmax = std::sqrt(static_cast<double>(dim)) * (g / 2);
  return shell_of(kmax) + 1;
}

double mean_cluster_size(const std::vector<double>& E, std::size_t K_hi) {
  double s = 0, sk = 0;
  for (std::size_t K = 0; K < E.size() && K <= K_hi; ++K) {
    s += E[K];
    sk += static_cast<double>(K) * E[K];
  }
  return sk > 0 ? s / sk : NAN;
}

double peak_wavenumber(const std::vector<double>& E) {
  double best = 0;
  std::size_t arg = 0;
  for (std::size_t K = 1; K < E.size(); ++K)
    if (E[K] > best) {
      best = E[K];
      arg = K;
    }
  return arg > 0 ? static_cast<double>(arg) : NAN;
}

}  // namespace density
}  // namespace granular
