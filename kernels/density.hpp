// Density measurements on a g^d grid of sub-boxes (docs/PHYSICS.md, "Density measurements"): particle binning, the PDF
// of rho/rho_m and its exponential tail, the shell sums of an r2c power spectrum, and least-squares power-law fits.
// Pure per-rank compute: no MPI. comm/fft_grid.hpp moves the partial grids between ranks; app/analysis.hpp puts
// the pieces together.
//
// Grid layout, used everywhere in the analysis: cells are stored x-plane by x-plane (x slowest), cell
// (ix, iy, iz) at ix * plane + iy * g + iz in 3D and (ix, iy) at ix * plane + iy in 2D, plane = g^(d-1). This is
// FFTW's row-major order, so a rank's slab of x-planes is one contiguous block.
#pragma once
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "kernels/fixed_point.hpp"

namespace granular {

// y = prefactor * t^exponent fitted by least squares of log y on log t over the points with t_lo <= t <= t_hi
// (and t, y > 0, finite). exponent_stderr is the usual standard error of the slope from the residuals
// (s^2 / Sxx, s^2 = SSR / (n - 2)); NaN with fewer than 3 points (2 points give the exponent, no error bar).
// t_lo, t_hi are the smallest and largest t actually used.
struct PowerFit {
  double exponent = NAN, exponent_stderr = NAN, prefactor = NAN, t_lo = NAN, t_hi = NAN;
  int points = 0;
};
PowerFit fit_power_law(const std::vector<double>& t, const std::vector<double>& y, double t_lo, double t_hi);

namespace density {

struct Grid {
  int dim = 3;
  int g = 32;
  double L = 1;
  std::size_t plane() const { return dim == 3 ? static_cast<std::size_t>(g) * g : static_cast<std::size_t>(g); }
  std::size_t cells() const { return plane() * static_cast<std::size_t>(g); }
};

// Cell index along one axis of a coordinate, wrapped periodically (robust to x == L after rounding, and to
// coordinates slightly outside [0, L)).
int cell_of(double x, const Grid& grid);

// The x-planes that deposit() will touch for these particles, sorted and unique. With cloud-in-cell a particle
// touches its plane and the next (periodically).
void touched_planes(const Grid& grid, bool cic, const double* x0, std::size_t n, std::vector<int>& planes);

// Adds each particle's weight (1 per particle; nearest-grid-point or cloud-in-cell) and, if v is non-null, its
// weighted velocity components to the cells: buf holds one block of plane() cells per touched plane, block
// slot_of_plane[ix] for plane ix, and per cell `fields` doubles: weight, then weight * v_k (k < dim) when v is
// given (fields = 1 + dim), so fields must be 1 without v. Cloud-in-cell is cell-centred: a particle at a cell's
// centre puts all its weight in that cell; otherwise it shares it over the 2^d nearest cells.
void deposit(const Grid& grid, bool cic, const double* const* x, const double* const* v, std::size_t n,
             const int* slot_of_plane, int fields, double* buf);
// The same sums in fixed point (kernels/fixed_point.hpp), each term truncated to 2^-60 units: the cells' totals do
// not depend on the order of the particles, nor (summed with the other ranks' in integers) on the decomposition.
// False if a term was not finite or reached 2^40 in magnitude (it then added nothing).
bool deposit_fixed(const Grid& grid, bool cic, const double* const* x, const double* const* v, std::size_t n,
                   const int* slot_of_plane, int fields, fixed::int128* buf);

// Adds to counts[b] (b < bins) the values in [b * hi / bins, (b + 1) * hi / bins); values outside [0, hi) are
// not counted (the caller normalizes by the total, so the PDF then integrates to the fraction inside).
void histogram(const double* values, std::size_t n, double hi, int bins, std::int64_t* counts);

// Slope of log(count) against bin centre over the bins whose centre is >= from and whose count is > 0, weighted
// by count (the variance of log(count) is about 1/count for Poisson counts): for an exponential tail
// pdf ~ exp(slope * rho) it is that (negative) slope. NaN with fewer than 3 such bins.
double exp_tail_slope(const std::vector<double>& edges, const std::vector<std::int64_t>& counts, double from);

// Spectrum shells: shell K holds the wave vectors with K - 1/2 < |k| <= K + 1/2 (k in units of 2 pi / L); shells
// K = 0 .. spectrum_shells(dim, g) - 1 cover every |k| of a g^d grid.
int spectrum_shells(int dim, int g);
inline int shell_of(double kmag) { return static_cast<int>(std::ceil(kmag - 0.5)); }
// Signed frequency of FFT index i on a g-point axis.
inline int wavenumber(std::ptrdiff_t i, int g) { return static_cast<int>(2 * i <= g ? i : i - g); }


// lambda = sum_K E(K) / sum_K K E(K) over K <= K_hi (the mean cluster size, in units of L: the wavelength of the
// mean wavenumber is lambda L, its inverse lambda L / 2 pi; NaN if the sums vanish). The analysis passes
// K_hi = g/2, the last complete shell: beyond it a shell holds only the corners of the k-cube.
double mean_cluster_size(const std::vector<double>& E, std::size_t K_hi = static_cast<std::size_t>(-1));
// The K >= 1 of the largest E(K) (the lowest such K on ties; NaN if there is none or E vanishes).
double peak_wavenumber(const std::vector<double>& E);

}  // namespace density
}  // namespace granular
