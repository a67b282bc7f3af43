// The paper's measurements at one analysis time (issue 3; definitions in PHYSICS.md): the density grid on g^d
// sub-boxes, its PDF and exponential tail, delta rho^2, the mean-flow and fluctuation energies, the power spectrum
// with its peak and the mean cluster size, box-counting dimensions of {rho >= c rho_m}, and the fields.h5 frames.
//
// The phases of measure(), all collective:
//   bin      each rank deposits its own particles into the x-planes they touch (kernels/density)
//   gather   the partial planes are summed onto FFTW-MPI's slab owners (comm/fft_grid, one Alltoallv)
//   reduce   per slab: rho = N_c / rho_m, E_k, delta rho^2 (exact, decomposition-independent sums), the histogram
//   spectrum r2c FFT of rho - 1 and shell sums (only with cfg.spectrum)
//   fractal  box counts of {rho >= c} on the slabs, boxes across slab boundaries completed by a reduction
// What cfg does not ask for is neither allocated nor computed: no FFTW plan without spectrum, no float grid
// without fields. Results are equal on every rank; the sums that feed E_k and drho2 are exact (same bits on any
// rank count), the spectrum agrees to round-off.
#pragma once
#include <mpi.h>

#include <cmath>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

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
  std::vector<double> fractal_thresholds{1.0, 3.5};
  bool fields = true;
  std::string fields_path;     // write fields.h5 frames (density grid, pdf, spectrum); empty = no file
  bool fields_append = false;  // continue an existing fields file (restart) instead of replacing it
};

// One analysis time. E_k = sum over cells |P_c|^2 / (2 M_c), E_f = E_total - E_k; drho2 = <(rho - 1)^2> (rho in
// units of rho_m); pdf on [pdf_edges[0], pdf_edges.back()) normalized by the number of cells, pdf_tail_slope the
// slope of log pdf over the bins from rho = 1 + sqrt(drho2) up (kernels/density.hpp exp_tail_slope);
// spectrum[K] = E(K) for K = spectrum_k[K] = 0, 1, ..., with sum_K E(K) = drho2; K_max its peak (K >= 1) and
// lambda = sum E / sum K E; df[i] the box-counting dimension of {rho >= fractal_thresholds[i]} with its standard
// error and the box sizes [df_eps_lo, df_eps_hi] it was fitted over (NaN: empty set or fewer than 2 sizes).
// Quantities not asked for stay NaN or empty.
struct Frame {
  double t = 0;
  std::int64_t step = 0;
  double E_k = 0, E_f = 0, drho2 = 0, lambda = NAN, K_max = NAN, pdf_tail_slope = NAN;
  std::vector<double> df, df_err;  // per threshold
  std::vector<double> df_eps_lo, df_eps_hi;  // per threshold: the box sizes the fit used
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
  // series.csv columns this configuration produces: E_k,E_f,drho2[,lambda,K_max][,pdf_slope]
  // [,df_<c>,df_<c>_err per threshold c]; row() gives the values in the same order.
  std::vector<std::string> columns() const;
  std::vector<double> row(const Frame& f) const;

  // The owned slab of the last measure()'s rho / rho_m: x-planes [x0(), x0() + nx()) in kernels/density.hpp's layout.
  const std::vector<double>& density_slab() const { return rho_; }
  std::ptrdiff_t x0() const;
  std::ptrdiff_t nx() const;

 private:
  MPI_Comm comm_ = MPI_COMM_NULL;
  AnalysisConfig cfg_;
  density::Grid grid_;
  std::unique_ptr<comm::FftGrid> fft_;
  std::unique_ptr<io::FieldsWriter> writer_;
  // buffers reused across measurements
  std::vector<int> planes_, slot_;
  std::vector<fixed::int128> partial_, slab_fixed_;
  std::vector<double> slab_, rho_, fluct_;
  std::vector<std::uint8_t> occupied_;
  std::vector<float> rho_f_;
};

}  // namespace granular
