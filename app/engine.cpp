// The engine's setup and step loop: the constructor, run() (the output folder, the checks, the initial state, the
// series, the first rebuild, then the step loop for the scene's dimension and contact flags), loop(), the
// per-step decision and stability checks, what is due (checkpoints, progress lines).
#include "app/engine.hpp"

#include <omp.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <fmt/core.h>
#include <memory>
#include <type_traits>

#include "app/stop_signal.hpp"
#include "io/checkpoint.hpp"
#include "kernels/errors.hpp"
#include "kernels/restitution.hpp"

namespace granular::detail {

namespace {

std::vector<std::int64_t> sample_steps(const Scene& sc) {
  std::vector<std::int64_t> s{0};
  const int n = sc.samples;
  for (int k = 0; k < n; ++k) {
    double t;
    if (sc.spacing == "log" && sc.t_first < sc.t_end)
      t = sc.t_first * std::pow(sc.t_end / sc.t_first, n > 1 ? static_cast<double>(k) / (n - 1) : 1.0);
    else
      t = sc.t_end * (k + 1.0) / n;
    s.push_back(std::clamp<std::int64_t>(std::llround(t / sc.dt), 1, sc.steps));
  }
  s.push_back(sc.steps);
  std::sort(s.begin(), s.end());
  s.erase(std::unique(s.begin(), s.end()), s.end());
  return s;
}

}  // namespace

Engine::Engine(MPI_Comm comm, Scene sc, const RunOptions& opt)
    : comm_(comm), sc_(std::move(sc)), opt_(opt), law_(sc_.law()), slab_(comm, sc_.dim, sc_.L, 2.0 * sc_.R + sc_.skin, sc_.particles) {
  MPI_Comm_rank(comm_, &rank_);
  MPI_Comm_size(comm_, &size_);
  threads_ = omp_get_max_threads();
  thread_slots_.resize(static_cast<std::size_t>(threads_));
  set_blocks(threads_, 1);
  p_.dim = sc_.dim;
  with_v_ = (law_.flags() & (kNormalDamping | kTangentialDamping)) != 0;
  dissipative_ = with_v_;
  if (opt_.hooks.slow_rank == rank_ && opt_.hooks.slow_factor > 0) test_slow_ = opt_.hooks.slow_factor;
}

Engine::Engine(MPI_Comm comm, Scene sc, const RunOptions& opt, RestartState restart)
    : Engine(comm, std::move(sc), opt) {
  p_ = std::move(restart.particles);
  p_.dim = sc_.dim;
  step0_ = restart.step;
  rebuilds_ = restart.rebuilds;
  restart_note_ = std::move(restart.note);
}

void Engine::write_checkpoint_now(std::int64_t step, const char* why) {
  catch_up(step);
  Scoped s(tm_, kIO);
  const double w0 = MPI_Wtime();
  CheckpointMeta m;
  m.step = step;
  m.time = static_cast<double>(step) * sc_.dt;
  m.dim = sc_.dim;
  m.box = sc_.L;
  m.particles = sc_.particles;
  m.scene_toml = sc_.resolved;
  m.seed = sc_.seed;
  m.rebuilds = rebuilds_;
  CheckpointWriteOptions wo;
  wo.fail_half_way = opt_.hooks.fail_checkpoint_write;
  wo.stall_seconds = opt_.hooks.stall_checkpoint_write_seconds;
  last_checkpoint_ = write_checkpoint(comm_, out_ + "/checkpoints", p_, m, sc_.keep, wo);
  last_ckpt_seconds_ = MPI_Wtime() - w0;
  last_ckpt_wall_ = MPI_Wtime();
  if (rank_ == 0 && !opt_.quiet)
    std::fprintf(stderr, "%scheckpoint (%s) step %lld -> %s (%.2f s)\n", isatty(2) ? "\r\033[K" : "", why,
                 static_cast<long long>(step), last_checkpoint_.c_str(), last_ckpt_seconds_);
}

void Engine::progress(std::int64_t step, bool force_line) {
  if (rank_ != 0 || opt_.quiet) return;
  const double now = MPI_Wtime();
  const bool tty = isatty(2);
  const double every = tty ? 0.5 : sc_.progress_seconds;
  if (!force_line && now - last_progress_ < every) return;
  last_progress_ = now;
  const double el = now - wall0_;
  const double done = static_cast<double>(step - step0_);
  const double rate = el > 0 ? done / el : 0;
  const double eta = rate > 0 ? static_cast<double>(sc_.steps - step) / rate : 0;
  std::fprintf(stderr, "%st = %.4g / %.4g  step %lld / %lld  %.0f steps/s  %.3g particle-steps/s  ETA %.0f s%s",
               tty ? "\r\033[K" : "", static_cast<double>(step) * sc_.dt, sc_.t_end, static_cast<long long>(step),
               static_cast<long long>(sc_.steps), rate, rate * static_cast<double>(sc_.particles), eta,
               tty ? "" : "\n");
  if (tty && force_line) std::fprintf(stderr, "\n");
}

template <int D>
StepDecision Engine::decide(std::int64_t step) {
  const DriftStats ds = fused_ready_ ? fused_ds_ : pending_kick_ ? integrate_first<D, true>() : integrate_first<D, false>();
  fused_ready_ = false;
  pending_kick_ = false;
  if (step == opt_.hooks.signal_at_step && rank_ == 0) g_signal = SIGUSR1;  // test hook: a signal at a known step
  StepDecision d;
  d.step2 = ds.step2;
  d.non_finite = !ds.finite;
  d.max_overlap = fstats_.max_overlap;
  d.signal = g_signal != 0;
  if (rank_ == 0) {
    const double now = MPI_Wtime();
    d.ckpt_wall = ckpt_wall_due(now);
    d.budget = budget_due(now);
  }
  {
    Scoped s(tm_, kComm);
    d.reduce(comm_);
  }
  check_stability<D>(step, d);
  return d;
}

// The stability checks of a step (collective: every rank throws the same error): a non-finite position or velocity,
// an overlap beyond stability.max_overlap, a step longer than the skin.
template <int D>
void Engine::check_stability(std::int64_t step, const StepDecision& d) {
  const double t = static_cast<double>(step) * sc_.dt;
  if (d.non_finite) {
    std::unique_ptr<UnstableError> e;
    const double* xs[3] = {p_.x[0].data(), p_.x[1].data(), p_.x[2].data()};
    const double* vs[3] = {p_.v[0].data(), p_.v[1].data(), p_.v[2].data()};
    const std::size_t i = std::min(first_non_finite(xs, D, p_.nlocal), first_non_finite(vs, D, p_.nlocal));
    if (i < p_.nlocal)
      e = std::make_unique<UnstableError>(fmt::format(
          "step {} (t = {:.6g}): particle {} has a non-finite position or velocity (last force evaluation: max "
          "overlap {:.3g} R): the integration blew up; reduce run.dt (now {:g}, stability limit {:.3g})",
          step, t, p_.id[i], fstats_.max_overlap / sc_.R, sc_.dt, stability_limit_dt(exact_.omega0, exact_.b)));
    comm::agree(comm_, e.get());
    throw UnstableError(fmt::format("step {}: a non-finite value appeared", step));
  }
  if (d.max_overlap > sc_.max_overlap_fraction * sc_.R)
    throw UnstableError(fmt::format(
        "step {} (t = {:.6g}): an overlap of {:.3g} R exceeds stability.max_overlap = {:g} R: contacts are not "
        "resolved; reduce run.dt (now {:g}; {:.1f} steps per collision) or the impact speeds, or raise "
        "contact.stiffness",
        step, t, d.max_overlap / sc_.R, sc_.max_overlap_fraction, sc_.dt, exact_.t_coll / sc_.dt));
  if (d.step2 > sc_.skin * sc_.skin)
    throw UnstableError(fmt::format(
        "step {} (t = {:.6g}): a particle moved {:.3g} in one step, more than the neighbour skin {:g}: contacts "
        "would be missed; reduce run.dt (now {:g}) or raise neighbor.skin",
        step, t, std::sqrt(d.step2), sc_.skin, sc_.dt));
}

// Runs fn on the master thread inside one parallel region, the team's other threads waiting at its end, where they
// run the tasks fn creates: the steps between two rebuilds (or samples, checkpoints, stops) share one region, so a
// step costs its tasks and one taskwait, not a fork and a join. An exception leaves the region as a value and is
// thrown again outside it.
template <class Fn>
void Engine::on_team(Fn&& fn) {
  if (threads_ <= 1) {
    fn();
    return;
  }
  std::exception_ptr err;
#pragma omp parallel
#pragma omp master
  {
    try {
      fn();
    } catch (...) {
      err = std::current_exception();
    }
  }
  if (err) std::rethrow_exception(err);
}

// The step loop. Each step: the kick-drift (joined to the previous step's graph when nothing came between), the
// decision, the rebuild when the lists expire, the step's task graph, then what is due (sample, checkpoint, stop).
// The team runs the steps until one needs a rebuild or has something due: those run outside its region (their
// kernels have parallel loops of their own), and the team takes the loop up again after them.
template <int D, unsigned F>
int Engine::loop() {
  std::int64_t step = step0_;
  cur_step_ = step;
  if (!restarted_) fstats_ = step_graph<D, F>(false, wake_, false);  // a(0); a restart takes a from the checkpoint
  if (from_file_) check_start_overlap(fstats_.max_overlap);
  max_overlap_run_ = std::max(max_overlap_run_, fstats_.max_overlap);
  if (sample_due(step)) {
    sample(step);
    ++next_sample_;
  }
  StepDecision d;
  bool rebuilt = false, graph_pending = false;
  int woke_from = wake_;
  auto something_due = [&] { return sample_due(step) || d.signal || d.budget || (step < sc_.steps && (cadence_due(step) || d.ckpt_wall)); };
  while (step < sc_.steps || graph_pending) {
    bool rebuild_now = false;
    on_team([&] {
      for (;;) {
        if (!graph_pending) {
          ++step;
          d = decide<D>(step);
          moved_bound_ += std::max(std::sqrt(d.step2), least_step_);
          cur_step_ = step;
          if (lists_expire(moved_bound_)) {
            rebuild_now = true;
            return;
          }
          woke_from = wake();
        }
        graph_pending = false;
        active_count_ += static_cast<double>(awake());
        owned_count_ += static_cast<double>(p_.nlocal);
        const bool due = something_due();
        // the next step's kick-drift joins this step's graph unless something needs this step's state first
        fstats_ = step_graph<D, F>(!rebuilt, woke_from, !due && step < sc_.steps);
        rebuilt = false;
        max_overlap_run_ = std::max(max_overlap_run_, fstats_.max_overlap);
        pending_kick_ = true;
        if (due || step == sc_.steps) return;
        progress(step, false);
      }
    });
    if (rebuild_now) {
      rebuild(step, false, d.step2);
      rebuilt = graph_pending = true;
      woke_from = wake_;
      continue;
    }
    const bool ckpt_now = step < sc_.steps && (cadence_due(step) || d.ckpt_wall);
    complete_step<D>();
    if (sample_due(step)) {
      sample(step);
      ++next_sample_;
    }
    if (d.signal || d.budget) {
      write_checkpoint_now(step, d.signal ? "signal" : "wall-time budget");
      finish(step, d.signal ? "signal" : "walltime");
      return kExitOk;
    }
    if (ckpt_now) write_checkpoint_now(step, "cadence");
    progress(step, false);
  }
  if (sc_.checkpoint_at_end) write_checkpoint_now(step, "end of run");
  finish(step, "t_end");
  return kExitOk;
}

int Engine::run() {
  out_ = opt_.out_dir.empty() ? sc_.out_dir : opt_.out_dir;
  {
    std::unique_ptr<Error> e;
    if (rank_ == 0) {
      std::error_code ec;
      std::filesystem::create_directories(out_ + "/checkpoints", ec);
      if (ec) e = std::make_unique<IOError>(out_ + ": cannot create the output folder: " + ec.message());
    }
    comm::agree(comm_, e.get());
  }
  placement_ = comm::check_placement(comm_, threads_);
  if (const std::string w = comm::placement_warning(placement_); rank_ == 0 && !opt_.quiet && !w.empty())
    std::fprintf(stderr, "%s\n", w.c_str());
  exact_ = sc_.exact();
  const double limit = stability_limit_dt(exact_.omega0, exact_.b);
  if (sc_.dt >= limit)
    throw InputError(fmt::format(
        "{}: run.dt = {:g} is beyond the integrator's stability limit {:.4g} for contact.stiffness = {:g}, gamma = {:g} "
        "({} convention); use run.dt <= {:.3g}",
        sc_.source, sc_.dt, limit, sc_.Y, sc_.gamma, sc_.convention, std::min(exact_.t_coll / 25.0, 0.5 * limit)));
  if (rank_ == 0 && !opt_.quiet) {
    if (exact_.overdamped && !exact_.clamped)
      std::fprintf(stderr, "warning: gamma = %g is at or past the critical damping %g: contacts do not rebound (r_n = 0)\n",
                   sc_.gamma, exact_.critical_gamma);
    else if (exact_.t_coll / sc_.dt < 10.0)
      std::fprintf(stderr, "warning: only %.1f steps per collision (run.dt = %g, t_coll = %.4g): restitution error is large\n",
                   exact_.t_coll / sc_.dt, sc_.dt, exact_.t_coll);
  }
  measured_ = measure_restitution(law_, sc_.dim, sc_.dt, sc_.restitution_phases, 4);
  if (stopped_before_start(comm_, "the restitution calibration")) return kExitOk;

  std::vector<std::vector<double>> keep_rows;
  if (!opt_.restart.empty()) {
    restarted_ = true;
  } else if (!sc_.initial_from.empty()) {
    init_from_file();
  } else {
    init_lattice();
  }
  if (sc_.analysis) {
    AnalysisConfig ac;
    ac.dim = sc_.dim;
    ac.L = sc_.L;
    ac.mass = sc_.mass;
    ac.particles = sc_.particles;
    ac.grid = sc_.grid;
    ac.cic = sc_.cic;
    ac.pdf = sc_.pdf;
    ac.pdf_bins = sc_.pdf_bins;
    ac.spectrum = sc_.spectrum;
    ac.fractal = sc_.fractal;
    ac.fractal_grid = sc_.fractal_grid;
    ac.fractal_thresholds = sc_.fractal_thresholds;
    ac.fields = sc_.fields;
    ac.fields_path = sc_.fields ? out_ + "/fields.h5" : std::string();
    ac.fields_append = restarted_;
    analyzer_ = std::make_unique<Analyzer>(comm_, ac);
    analysis_columns_ = analyzer_->columns();
  }
  columns_ = {"t", "E"};
  std::size_t q = 0;
  for (; q < analysis_columns_.size() && q < 2; ++q) columns_.push_back(analysis_columns_[q]);
  columns_.push_back("contacts");
  columns_.push_back("max_overlap");
  columns_.push_back("E_el");
  for (; q < analysis_columns_.size(); ++q) columns_.push_back(analysis_columns_[q]);
  columns_.push_back("step");
  if (restarted_ && rank_ == 0) {
    // continue the series of the earlier links of a chain: keep its rows up to the restart step
    std::vector<std::string> cols;
    std::vector<std::vector<double>> rows;
    if (read_series(out_ + "/series.csv", cols, rows) && cols == columns_)
      for (auto& r : rows)
        if (r.back() <= static_cast<double>(step0_)) keep_rows.push_back(r);
  }
  // the analysis columns' places in a series row, so that the report's growth fits see the earlier links too
  std::vector<std::size_t> acol;
  for (const auto& name : analysis_columns_)
    acol.push_back(static_cast<std::size_t>(std::find(columns_.begin(), columns_.end(), name) - columns_.begin()));
  const auto el = static_cast<std::size_t>(std::find(columns_.begin(), columns_.end(), "E_el") - columns_.begin());
  for (const auto& r : keep_rows) {
    series_t_.push_back(r[0]);
    series_E_.push_back(r[1]);
    if (analyzer_) {
      std::vector<double> arow;
      for (const std::size_t c : acol) arow.push_back(r[c]);
      analysis_rows_.push_back(std::move(arow));
    }
    if (std::isnan(E_initial_)) E_initial_ = r[1];
    if (std::isnan(Eel_initial_)) Eel_initial_ = r[el];
  }
  if (rank_ == 0) series_.open(out_ + "/series.csv", columns_, keep_rows);
  rebuild(step0_, restarted_);
  samples_ = sample_steps(sc_);
  next_sample_ = 0;
  while (next_sample_ < samples_.size() && samples_[next_sample_] <= step0_ && restarted_) ++next_sample_;
  wall0_ = MPI_Wtime();
  last_ckpt_wall_ = wall0_;
  last_progress_ = wall0_;
  int rc = 0;
  auto go = [&](auto dimc) {
    constexpr int D = decltype(dimc)::value;
    with_contact_flags(law_.flags(), [&](auto fc) { rc = loop<D, decltype(fc)::value>(); });
  };
  sc_.dim == 2 ? go(std::integral_constant<int, 2>{}) : go(std::integral_constant<int, 3>{});
  return rc;

}

}  // namespace granular::detail
