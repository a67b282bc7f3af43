// What the run measures as it goes: the energies (exact sums over the awake particles and the sleepers' buckets),
// the state hash, and a sample (a row of series.csv, the analysis frame, the energy check of a dissipative gas).
#include "app/engine.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <fmt/core.h>
#include <memory>
#include <vector>

#include "kernels/errors.hpp"
#include "kernels/hash.hpp"

namespace granular::detail {

template <class One>
comm::ExactAccumulator Engine::sum_over_awake(One one) {
  std::vector<comm::ExactAccumulator> mine(static_cast<std::size_t>(blocks()));  // per block, merged exactly
  for_blocks([&](int b) {
    comm::ExactAccumulator acc;  // the task's own until its end (the blocks' slots share cache lines)
    in_block(b, 0, wake_, [&](auto at, std::size_t i0, std::size_t i1) {
      for (std::size_t q = i0; q < i1; ++q) one(at(q), acc);
    });
    mine[static_cast<std::size_t>(b)] = acc;
  });
  comm::ExactAccumulator acc;
  for (const auto& m : mine) acc.merge(m);
  return acc;
}

// Elastic energy stored in the contacts, (1/2) m k xi^2 per touching pair (k = s Y), each pair seen from both
// sides: an exact sum, so kinetic + elastic energy is conserved by an elastic gas up to the integrator's error.
// Only the awake particles' lists, and in them only the entries the force loop's gate lets through (gap <= M), can
// hold a contact (a touching pair has both ends awake); the others add nothing to the exact sum, so they are
// skipped, and the sleepers' positions need not be caught up for it.
double Engine::elastic_energy() {
  const double hL = 0.5 * sc_.L, M = moved_bound_;
  const comm::ExactAccumulator acc = sum_over_awake([&](std::size_t i, comm::ExactAccumulator& mine) {
    for (std::uint32_t q = nl_.offset[i]; q < nl_.offset[i + 1]; ++q) {
      if (static_cast<double>(nl_.gap[q]) > M) continue;
      const std::uint32_t j = nl_.index[q];
      double r2 = 0;
      for (int k = 0; k < sc_.dim; ++k) {
        const double d = min_image(p_.x[k][i] - p_.x[k][j], sc_.L, hL);
        r2 += d * d;
      }
      if (r2 < law_.two_r_sq) {
        const double xi = law_.two_r - std::sqrt(r2);
        mine.add(0.25 * law_.k * xi * xi);
      }
    }
  });
  return sc_.mass * acc.global(comm_);
}

// Exact, so it may be summed in any grouping: the awake particles now, the sleepers' buckets as they were summed
// when they went to sleep (their v has not changed since).
double Engine::kinetic_energy() {
  comm::ExactAccumulator acc = sum_over_awake([&](std::size_t i, comm::ExactAccumulator& mine) {
    double v2 = 0;
    for (int k = 0; k < sc_.dim; ++k) v2 += p_.v[k][i] * p_.v[k][i];
    mine.add(v2);
  });
  for (int k = std::max(wake_, 1); k <= kWakeBuckets; ++k) acc.merge(sleep_v2_[static_cast<std::size_t>(k)]);
  return 0.5 * sc_.mass * acc.global(comm_);
}

std::string Engine::state_hash() {
  HashLanes h;
  double w[6];
  for (std::size_t i = 0; i < p_.nlocal; ++i) {
    for (int k = 0; k < sc_.dim; ++k) {
      w[k] = p_.x[k][i];
      w[sc_.dim + k] = p_.v[k][i];
    }
    h.add(p_.id[i], w, 2 * sc_.dim);
  }
  std::uint64_t all[2] = {h.a, h.b};
  comm::all_reduce(comm_, all, 2, comm::Reduce::Sum);
  return fmt::format("{:016x}{:016x}", all[0], all[1]);
}

void Engine::sample(std::int64_t step) {
  if (analyzer_) catch_up(step);  // the energies need no sleeper's position (see elastic_energy)
  Scoped s(tm_, kAnalysis);
  const double t = static_cast<double>(step) * sc_.dt;
  const double E = kinetic_energy();
  const double E_el = elastic_energy();
  const std::uint64_t call = comm::all_reduced(comm_, static_cast<std::uint64_t>(fstats_.contacts), comm::Reduce::Sum);
  const double moall = comm::all_reduced(comm_, fstats_.max_overlap, comm::Reduce::Max);
  if (std::isnan(E_initial_)) E_initial_ = E;
  if (std::isnan(Eel_initial_)) Eel_initial_ = E_el;
  Eel_last_ = E_el;
  // A state file may start with contacts whose stored energy turns kinetic as they open: there the check is on the
  // total E + E_el (the lattice starts with none, and its check stays on E alone).
  const double E_chk = sc_.initial_from.empty() ? E : E + E_el;
  if (dissipative_ && sc_.check_energy && std::isfinite(E_prev_sample_) && E_chk > 1.05 * E_prev_sample_ + 1e-12 * E_initial_)
    throw UnstableError(fmt::format(
        "step {} (t = {:.6g}): the {} energy of a dissipative gas rose from {:.6g} to {:.6g}: the integration is "
        "unstable; reduce run.dt (now {:g}) or contact.stiffness",
        step, t, sc_.initial_from.empty() ? "kinetic" : "total (kinetic + elastic)", E_prev_sample_, E_chk, sc_.dt));
  E_prev_sample_ = E_chk;
  E_last_ = E;
  series_t_.push_back(t);
  series_E_.push_back(E);
  std::vector<double> arow;
  if (analyzer_) {
    const double* x[3] = {p_.x[0].data(), p_.x[1].data(), p_.x[2].data()};
    const double* v[3] = {p_.v[0].data(), p_.v[1].data(), p_.v[2].data()};
    Frame f = analyzer_->measure(x, v, p_.nlocal, t, step, E);
    if (sc_.fields) {
      Scoped io(tm_, kIO);
      analyzer_->write_frame(f);
    }
    arow = analyzer_->row(f);
    analysis_rows_.push_back(arow);
  }
  std::unique_ptr<Error> series_error;
  if (rank_ == 0) {
    std::vector<double> row{t, E};
    // E_k, E_f right after E (contract order), then contacts, max_overlap, then the rest of the analysis columns
    std::size_t q = 0;
    for (; q < analysis_columns_.size() && q < 2; ++q) row.push_back(arow[q]);
    row.push_back(static_cast<double>(call / 2));
    row.push_back(moall / sc_.R);
    row.push_back(E_el);
    for (; q < analysis_columns_.size(); ++q) row.push_back(arow[q]);
    row.push_back(static_cast<double>(step));
    try {
      series_.row(row);
    } catch (const Error& e) {
      series_error = std::make_unique<Error>(e);
    }
  }
  comm::agree(comm_, series_error.get());  // rank 0 writes: a failed row (disk full) ends every rank with exit 4
}

}  // namespace granular::detail
