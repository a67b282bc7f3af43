// The paper's measurements at one analysis time (definitions in docs/PHYSICS.md): the density grid on g^d
// sub-boxes, its PDF and exponential tail, delta rho^2, the mean-flow and fluctuation energies, the power spectrum
// with its peak and the mean cluster size, box-counting dimensions of {rho >= c rho_m}, and the fields.h5 frames.
//
// The phases of measure(), all collective:
//   bin      each rank deposits its own particles into the x-planes they touch (kernels/density)
//   gather   the partial planes are summed onto FFTW-MPI's slab owners (comm/fft_grid, one Alltoallv)
//   reduce   per slab: rho = N_c / rho_m, E_k, delta rho^2 (exact, decomposition-independent sums), the histogram
//   spectrum r2c FFT of rho - 1 and shell sums (only with cfg.spectrum)
//   fractal  box counts of {rho >= c} on the slabs of the fractal grid (binned and gathered like the density when
//            it has its own size), boxes across slab boundaries completed by a reduction
// What cfg does not ask for is neither allocated nor computed: no FFTW plan without spectrum, no float grid
// without fields. Results are equal on every rank; the sums that feed E_k and drho2 are exact (same bits on any
// rank count), and so is the spectrum (a row-column transform with its shells summed in fixed point).
#pragma once
#include <mpi.h>

#include <cmath>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "comm/runtime.hpp"
#include "kernels/density.hpp"  // PowerFit, fit_power_law

namespace granular {

namespace comm {
class FftGrid;
}
namespace io {
class FieldsWriter;
}

struct AnalysisConfig {
  int dim = 3;
  double L = 0;
  double mass = 1;
  std::int64_t particles = 0;  // informative: rho_m is computed from the particles actually passed to measure()
  int grid = 32;               // g: g^d sub-boxes
  bool cic = false;            // cloud-in-cell instead of counts
  bool pdf = true;
  int pdf_bins = 60;
  double pdf_max = 0;  // 0 = automatic range [0, max rho]; otherwise [0, pdf_max) and the PDF integrates to the
                       // fraction of cells inside
  bool spectrum = true;
  bool fractal = true;
  // g_f: the box counting's own g_f^d grid (0: the density grid). Box counting wants fine cells (many box sizes)
  // and the PDF and spectrum want full ones (little shot noise), so a scene resolves 0 to about 8 particles per
  // cell (app/scene.cpp), the paper's 50^3 for its 1e6 particles.
  int fractal_grid = 0;
  std::vector<double> fractal_thresholds{1.0, 3.5};
  bool fields = true;
  std::string fields_path;     // write fields.h5 frames (density grid, pdf, spectrum); empty = no file
  bool fields_append = false;  // continue an existing fields file (restart) instead of replacing it
};

// One analysis time. E_k = sum over cells |P_c|^2 / (2 M_c), E_f = E_total - E_k; drho2 = <(rho - 1)^2> (rho in
// units of rho_m) and drho2_excess = drho2 - shot_noise, shot_noise = 1/rho_m for counts ((2/3)^d / rho_m for
// cloud-in-cell), the variance independent (Poisson) particles would give; pdf on [pdf_edges[0], pdf_edges.back())
// normalized by the number of cells (in count mode the edges lie half-way between integer counts, so every bin
// holds the same number of possible counts), pdf_tail_slope the slope of log pdf over the bins from
// rho = 1 + sqrt(drho2) up (kernels/density.hpp exp_tail_slope); spectrum[K] = E(K) for K = spectrum_k[K] = 0,
// 1, ..., with sum_K E(K) = drho2; K_max its peak (K >= 1) and lambda = sum E / sum K E over the complete shells
// 1 <= K <= g/2 (in units of L: lambda L is the wavelength of the mean wavenumber; lambda L / 2 pi its inverse);
// df[i] the box-counting dimension of {rho_f >= fractal_thresholds[i]} on the g_f^d grid, with its standard error,
// the box sizes df_box_sizes (lengths) and counts df_counts[i] it was fitted over, the fit range
// [df_eps_lo, df_eps_hi] (NaN: empty set or fewer than 2 sizes). Quantities not asked for stay NaN or empty.
struct Frame {
  double t = 0;
  std::int64_t step = 0;
  double E_k = 0, E_f = 0, drho2 = 0, drho2_excess = NAN, shot_noise = NAN, lambda = NAN, K_max = NAN,
         pdf_tail_slope = NAN;
  std::vector<double> df, df_err;  // per threshold
  std::vector<double> df_eps_lo, df_eps_hi;  // per threshold: the box sizes the fit used
  int df_grid = 0;                          // g_f
  std::vector<double> df_box_sizes;         // eps = s L / g_f, the same for every threshold
  std::vector<std::vector<std::int64_t>> df_counts;  // per threshold, per box size
  std::vector<double> pdf_edges, pdf, spectrum_k, spectrum;  // equal on all ranks
};

class Analyzer {
 public:
  // Collective. Throws InputError for an unusable configuration (dimension, grid < 2, L <= 0, pdf_bins < 1).
  Analyzer(MPI_Comm comm, const AnalysisConfig& cfg);
  ~Analyzer();
  Analyzer(const Analyzer&) = delete;
  Analyzer& operator=(const Analyzer&) = delete;

  // Collective. x[k], v[k] (k < dim) point at n owned particles; positions in [0, L) (others are wrapped).
  // E_total = (1/2) m sum v^2 over all particles. Throws InputError if no rank has a particle.
  Frame measure(const double* const* x, const double* const* v, std::size_t n, double t, std::int64_t step,
                double E_total);
  // Collective parallel-HDF5 append of /frames/NNNNNN to cfg.fields_path: the frame's vectors and the density
  // grid of the last measure(). Throws InputError if the configuration has no fields file.
  void write_frame(const Frame& f);
  // series.csv columns this configuration produces: E_k,E_f,drho2,drho2_excess[,lambda,K_max][,pdf_slope]
  // [,df_<c>,df_<c>_err per threshold c]; row() gives the values in the same order.
  std::vector<std::string> columns() const;
  std::vector<double> row(const Frame& f) const;

  // The owned slab of the last measure()'s rho / rho_m: x-planes [x0(), x0() + nx()) in kernels/density.hpp's layout.
  const std::vector<double>& density_slab() const { return rho_; }
  std::ptrdiff_t x0() const;
  std::ptrdiff_t nx() const;
  // The last measure()'s frame (nullptr before the first).
  const Frame* last() const { return has_last_ ? &last_ : nullptr; }
  // The box counting's grid side g_f (the density grid's when cfg.fractal_grid is 0 or equal to it).
  int fractal_grid() const { return fgrid_.g; }

 private:
  comm::OwnComm own_;  // a message space of the analysis's own
  MPI_Comm comm_ = own_.get();
  AnalysisConfig cfg_;
  density::Grid grid_, fgrid_;
  std::unique_ptr<comm::FftGrid> fft_;
  std::unique_ptr<comm::FftGrid> ffft_;  // the fractal grid's slabs, when it is not the density grid
  std::unique_ptr<io::FieldsWriter> writer_;
  // buffers reused across measurements
  std::vector<int> planes_, slot_;
  std::vector<fixed::int128> partial_, slab_fixed_;
  std::vector<double> slab_, rho_, fluct_, frho_;
  std::vector<std::uint8_t> occupied_;
  std::vector<float> rho_f_, frho_f_;
  Frame last_;
  bool has_last_ = false;
};

}  // namespace granular
