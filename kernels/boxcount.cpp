#include "kernels/boxcount.hpp"

#include <cmath>

namespace granular::boxcount {

std::vector<int> box_sizes(int g) {
  std::vector<int> s;
  for (int b = 1; 4 * b <= g; ++b)
    if (g % b == 0) s.push_back(b);
  if (s.size() >= 4) return s;
  s.clear();
  const int base = g % 2 == 0 ? 2 : (g % 3 == 0 ? 3 : 2);
  for (long b = 1; 4 * b <= g; b *= base) s.push_back(static_cast<int>(b));
  if (s.empty()) s.push_back(1);
  return s;
}

void coarsen(int dim, int g, int s, std::ptrdiff_t x0, std::ptrdiff_t nx, const std::uint8_t* fine, double* coarse) {
  const int cg = boxes_per_axis(g, s);
  const int ny = dim == 3 ? g : 1, cny = dim == 3 ? cg : 1;
  const std::size_t cplane = static_cast<std::size_t>(cg) * cny;
  const std::ptrdiff_t X0 = x0 / s;
  for (std::ptrdiff_t i = 0; i < nx; ++i) {
    const std::size_t X = static_cast<std::size_t>((x0 + i) / s - X0);
    for (int j = 0; j < ny; ++j) {
      const std::uint8_t* row = fine + (static_cast<std::size_t>(i) * ny + j) * g;
      double* crow = coarse + X * cplane + static_cast<std::size_t>(j / s) * cg;
      for (int l = 0; l < g; ++l)
        if (row[l]) crow[l / s] = 1.0;
    }
  }
}

std::int64_t count_boxes(int dim, int g, int s, const std::uint8_t* occupied) {
  const int cg = boxes_per_axis(g, s);
  const std::size_t n = static_cast<std::size_t>(cg) * cg * (dim == 3 ? cg : 1);
  std::vector<double> coarse(n, 0.0);
  coarsen(dim, g, s, 0, g, occupied, coarse.data());
  std::int64_t c = 0;
  for (double b : coarse) c += b > 0;
  return c;
}

PowerFit dimension_fit(const std::vector<int>& sizes, const std::vector<std::int64_t>& counts, int g, double L) {
  std::vector<double> eps, N;
  for (std::size_t j = 0; j < sizes.size() && j < counts.size(); ++j) {
    eps.push_back(sizes[j] * L / g);
    N.push_back(static_cast<double>(counts[j]));
  }
  PowerFit f = fit_power_law(eps, N, 0, INFINITY);
  f.exponent = -f.exponent;  // D = -dlog N / dlog eps
  return f;
}

PowerFit box_dimension(int dim, int g, double L, const std::uint8_t* occupied) {
  std::vector<int> sizes = box_sizes(g);
  std::vector<std::int64_t> counts;
  for (int s : sizes) counts.push_back(count_boxes(dim, g, s, occupied));
  return dimension_fit(sizes, counts, g, L);
}

}  // namespace granular::boxcount
