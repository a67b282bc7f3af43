#include "app/analysis.hpp"

#include <algorithm>
#include <limits>

#include <fmt/format.h>

#include "comm/collective.hpp"
#include "comm/fft_grid.hpp"
#include "io/fields.hpp"
#include "kernels/boxcount.hpp"
#include "kernels/errors.hpp"

namespace granular {

Analyzer::Analyzer(MPI_Comm comm, const AnalysisConfig& cfg) : own_(comm), cfg_(cfg) {
  if (cfg.dim != 2 && cfg.dim != 3) throw InputError(fmt::format("analysis: dimension must be 2 or 3, not {}", cfg.dim));
  if (cfg.grid < 2) throw InputError(fmt::format("analysis.grid must be at least 2, not {}", cfg.grid));
  if (!(cfg.L > 0)) throw InputError(fmt::format("analysis: the box side must be positive, not {}", cfg.L));
  if (cfg.pdf && cfg.pdf_bins < 1) throw InputError(fmt::format("analysis.pdf_bins must be >= 1, not {}", cfg.pdf_bins));
  if (cfg.pdf && cfg.pdf_max < 0) throw InputError(fmt::format("analysis.pdf_max must be >= 0, not {}", cfg.pdf_max));
  if (cfg.fractal_grid != 0 && cfg.fractal_grid < 2)
    throw InputError(fmt::format("analysis.fractal_grid must be at least 2 (or 0), not {}", cfg.fractal_grid));
  grid_ = density::Grid{cfg.dim, cfg.grid, cfg.L};
  fgrid_ = density::Grid{cfg.dim, cfg.fractal_grid > 0 ? cfg.fractal_grid : cfg.grid, cfg.L};
  fft_ = std::make_unique<comm::FftGrid>(comm_, cfg.dim, cfg.grid, cfg.spectrum);
  if (cfg.fractal && fgrid_.g != grid_.g) ffft_ = std::make_unique<comm::FftGrid>(comm_, cfg.dim, fgrid_.g, false);
  if (cfg.fields && !cfg.fields_path.empty())
    writer_ = std::make_unique<io::FieldsWriter>(comm_, cfg.fields_path, cfg.dim, cfg.grid, cfg.L, cfg.fields_append,
                                                 ffft_ ? fgrid_.g : 0);
}

Analyzer::~Analyzer() {
  writer_.reset();
  ffft_.reset();
  fft_.reset();
}

std::ptrdiff_t Analyzer::x0() const { return fft_->x0(); }
std::ptrdiff_t Analyzer::nx() const { return fft_->nx(); }

Frame Analyzer::measure(const double* const* x, const double* const* v, std::size_t n, double t, std::int64_t step,
                        double E_total) {
  Frame f;
  f.t = t;
  f.step = step;
  const int d = cfg_.dim;
  const int fields = 1 + d;  // weight, weighted velocity
  const std::size_t plane = grid_.plane(), width = plane * fields;
  const double cells = static_cast<double>(grid_.cells());

  const std::int64_t ntot = comm::all_reduced(comm_, static_cast<std::int64_t>(n), comm::Reduce::Sum);
  if (ntot == 0) throw InputError("analysis: no particles to measure");

  // bin: the planes this rank's particles touch
  density::touched_planes(grid_, cfg_.cic, x[0], n, planes_);
  slot_.assign(static_cast<std::size_t>(grid_.g), -1);
  for (std::size_t s = 0; s < planes_.size(); ++s) slot_[planes_[s]] = static_cast<int>(s);
  // in fixed point, so that every cell's sums, and all that is measured from them, are the same bits on any
  // decomposition and in any particle order
  partial_.assign(planes_.size() * width, 0);
  const int bad = density::deposit_fixed(grid_, cfg_.cic, x, v, n, slot_.data(), fields, partial_.data()) ? 0 : 1;
  const int anybad = comm::all_reduced(comm_, bad, comm::Reduce::Max);
  if (anybad)
    throw UnstableError(fmt::format("t = {:g}: a velocity of 2^40 or more (or not finite) reached the density grid", t));

  // gather onto the FFT slabs
  const std::size_t local = fft_->local_cells();
  slab_fixed_.resize(local * fields);
  comm::sum_planes_to_owners(comm_, fft_->layout(), planes_, partial_.data(), width, slab_fixed_.data());
  slab_.resize(local * fields);
  for (std::size_t c = 0; c < slab_.size(); ++c) slab_[c] = fixed::to_double(slab_fixed_[c]);

  // reduce: rho, E_k, drho2, max
  const double rho_m = static_cast<double>(ntot) / cells;
  rho_.resize(local);
  comm::ExactAccumulator ek, var;
  double rmax = 0;
  for (std::size_t c = 0; c < local; ++c) {
    const double* s = &slab_[c * fields];
    const double r = s[0] / rho_m;
    rho_[c] = r;
    rmax = std::max(rmax, r);
    var.add((r - 1) * (r - 1));
    if (s[0] > 0) {
      double p2 = 0;
      for (int k = 0; k < d; ++k) p2 += s[1 + k] * s[1 + k];
      ek.add(cfg_.mass * p2 / (2 * s[0]));  // |P_c|^2 / (2 M_c) with P_c = m sum w v, M_c = m sum w
    }
  }
  f.E_k = ek.global(comm_);
  f.E_f = E_total - f.E_k;
  f.drho2 = var.global(comm_) / cells;
  // independent particles: the count of a cell is binomial, variance (1 - 1/cells) n_bar ~ n_bar, so
  // <(rho - 1)^2> = 1/n_bar; cloud-in-cell shares a particle over 2^d cells, <w^2> = (2/3) per axis
  f.shot_noise = (cfg_.cic ? std::pow(2.0 / 3.0, d) : 1.0) / rho_m;
  f.drho2_excess = f.drho2 - f.shot_noise;
  const double gmax = comm::all_reduced(comm_, rmax, comm::Reduce::Max);

  if (cfg_.pdf && !cfg_.cic) {
    // counts are integers: bins of m whole counts with edges half-way between counts, (b m - 1/2) / rho_m, so no
    // bin holds one count more than its neighbour (a comb) and a lattice of equal counts fills one bin. Counts
    // n < top are binned: top = max count + 1, or the counts below pdf_max.
    const std::int64_t top = cfg_.pdf_max > 0 ? static_cast<std::int64_t>(std::ceil(cfg_.pdf_max * rho_m))
                                              : static_cast<std::int64_t>(std::llround(gmax * rho_m)) + 1;
    const std::int64_t m = std::max<std::int64_t>(1, (top + cfg_.pdf_bins - 1) / cfg_.pdf_bins);
    const int bins = static_cast<int>(std::max<std::int64_t>(1, (top + m - 1) / m));
    std::vector<std::int64_t> gc(bins, 0);  // this rank's counts, then every rank's
    for (std::size_t c = 0; c < local; ++c) {
      const std::int64_t cnt = std::llround(slab_[c * fields]);
      if (cnt < top) gc[static_cast<std::size_t>(cnt / m)] += 1;
    }
    comm::all_reduce(comm_, gc.data(), bins, comm::Reduce::Sum);
    const double w = static_cast<double>(m) / rho_m;
    f.pdf_edges.resize(bins + 1);
    for (int b = 0; b <= bins; ++b) f.pdf_edges[b] = (static_cast<double>(b * m) - 0.5) / rho_m;
    f.pdf.resize(bins);
    for (int b = 0; b < bins; ++b) f.pdf[b] = static_cast<double>(gc[b]) / (cells * w);
    f.pdf_tail_slope = density::exp_tail_slope(f.pdf_edges, gc, 1 + std::sqrt(f.drho2));
  } else if (cfg_.pdf) {
    const int bins = cfg_.pdf_bins;
    const double hi = cfg_.pdf_max > 0 ? cfg_.pdf_max : (gmax > 0 ? std::nextafter(gmax, INFINITY) : 1.0);
    std::vector<std::int64_t> gc(bins, 0);  // this rank's counts, then every rank's
    density::histogram(rho_.data(), local, hi, bins, gc.data());
    comm::all_reduce(comm_, gc.data(), bins, comm::Reduce::Sum);
    const double w = hi / bins;
    f.pdf_edges.resize(bins + 1);
    for (int b = 0; b <= bins; ++b) f.pdf_edges[b] = hi * b / bins;
    f.pdf.resize(bins);
    for (int b = 0; b < bins; ++b) f.pdf[b] = static_cast<double>(gc[b]) / (cells * w);
    // the tail: one standard deviation above the mean and beyond
    f.pdf_tail_slope = density::exp_tail_slope(f.pdf_edges, gc, 1 + std::sqrt(f.drho2));
  }

  if (cfg_.spectrum) {
    fluct_.resize(local);
    for (std::size_t c = 0; c < local; ++c) fluct_[c] = rho_[c] - 1;
    f.spectrum = fft_->spectrum(fluct_.data());
    f.spectrum_k.resize(f.spectrum.size());
    for (std::size_t K = 0; K < f.spectrum.size(); ++K) f.spectrum_k[K] = static_cast<double>(K);
    f.lambda = density::mean_cluster_size(f.spectrum, static_cast<std::size_t>(grid_.g / 2));
    f.K_max = density::peak_wavenumber(f.spectrum);
  }

  if (cfg_.fractal) {
    // the box counting's grid: the density grid, or its own g_f^d counts binned and gathered like the density
    const comm::FftGrid& fg = ffft_ ? *ffft_ : *fft_;
    const std::size_t flocal = fg.local_cells();
    if (ffft_) {
      density::touched_planes(fgrid_, cfg_.cic, x[0], n, planes_);
      slot_.assign(static_cast<std::size_t>(fgrid_.g), -1);
      for (std::size_t s = 0; s < planes_.size(); ++s) slot_[planes_[s]] = static_cast<int>(s);
      partial_.assign(planes_.size() * fgrid_.plane(), 0);
      density::deposit_fixed(fgrid_, cfg_.cic, x, nullptr, n, slot_.data(), 1, partial_.data());  // (weights <= 1)
      slab_fixed_.resize(flocal);
      comm::sum_planes_to_owners(comm_, fg.layout(), planes_, partial_.data(), fgrid_.plane(), slab_fixed_.data());
      const double frho_m = static_cast<double>(ntot) / static_cast<double>(fgrid_.cells());
      frho_.resize(flocal);
      for (std::size_t c = 0; c < flocal; ++c) frho_[c] = fixed::to_double(slab_fixed_[c]) / frho_m;
    }
    const std::vector<double>& rf = ffft_ ? frho_ : rho_;
    const std::vector<int> sizes = boxcount::box_sizes(fgrid_.g);
    f.df_grid = fgrid_.g;
    for (int s : sizes) f.df_box_sizes.push_back(s * fgrid_.L / fgrid_.g);
    occupied_.resize(flocal);
    for (double c : cfg_.fractal_thresholds) {
      for (std::size_t i = 0; i < flocal; ++i) occupied_[i] = rf[i] >= c;
      const std::vector<std::int64_t> counts = fg.box_counts(occupied_.data(), sizes);
      PowerFit fit = boxcount::dimension_fit(sizes, counts, fgrid_.g, fgrid_.L);
      f.df.push_back(fit.exponent);
      f.df_err.push_back(fit.exponent_stderr);
      f.df_eps_lo.push_back(fit.t_lo);
      f.df_eps_hi.push_back(fit.t_hi);
      f.df_counts.push_back(counts);
    }
  }

  if (writer_) {
    rho_f_.resize(local);
    for (std::size_t c = 0; c < local; ++c) rho_f_[c] = static_cast<float>(rho_[c]);
    if (ffft_) {
      frho_f_.resize(frho_.size());
      for (std::size_t c = 0; c < frho_.size(); ++c) frho_f_[c] = static_cast<float>(frho_[c]);
    }
  }
  // the sums' scratch is not held between samples (peak memory: a rebuild comes in between); the densities stay,
  // for density_slab and write_frame
  std::vector<fixed::int128>().swap(partial_);
  std::vector<fixed::int128>().swap(slab_fixed_);
  std::vector<double>().swap(slab_);
  std::vector<double>().swap(fluct_);
  std::vector<std::uint8_t>().swap(occupied_);
  last_ = f;
  has_last_ = true;
  return f;
}

void Analyzer::write_frame(const Frame& f) {
  if (!writer_) throw InputError("analysis: write_frame without a fields file (analysis.fields with a path)");
  writer_->write(f.t, f.step, rho_f_.data(), fft_->x0(), fft_->nx(), f.pdf_edges, f.pdf, f.spectrum_k, f.spectrum,
                 ffft_ ? frho_f_.data() : nullptr, ffft_ ? ffft_->x0() : 0, ffft_ ? ffft_->nx() : 0);
}

std::vector<std::string> Analyzer::columns() const {
  std::vector<std::string> c{"E_k", "E_f", "drho2", "drho2_excess"};
  if (cfg_.spectrum) {
    c.push_back("lambda");
    c.push_back("K_max");
  }
  if (cfg_.pdf) c.push_back("pdf_slope");
  if (cfg_.fractal)
    for (double th : cfg_.fractal_thresholds) {
      c.push_back(fmt::format("df_{}", th));
      c.push_back(fmt::format("df_{}_err", th));
    }
  return c;
}

std::vector<double> Analyzer::row(const Frame& f) const {
  std::vector<double> r{f.E_k, f.E_f, f.drho2, f.drho2_excess};
  if (cfg_.spectrum) {
    r.push_back(f.lambda);
    r.push_back(f.K_max);
  }
  if (cfg_.pdf) r.push_back(f.pdf_tail_slope);
  if (cfg_.fractal)
    for (std::size_t i = 0; i < cfg_.fractal_thresholds.size(); ++i) {
      r.push_back(i < f.df.size() ? f.df[i] : NAN);
      r.push_back(i < f.df_err.size() ? f.df_err[i] : NAN);
    }
  return r;
}

}  // namespace granular
