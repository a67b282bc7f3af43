// The run's report: report.json (the fits, growth laws, box counting, timers, task statistics, balance, memory,
// communication) and the tables printed at the end (finish), with the timers and the task statistics reduced over
// the ranks (timers_json, tasks_json).
#include "app/engine.hpp"

#include <sys/resource.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <fmt/core.h>
#include <vector>

#include "app/haff.hpp"
#include "io/checkpoint.hpp"
#include "kernels/fit.hpp"
#include "kernels/restitution.hpp"

#ifndef GRANULAR_VERSION
#define GRANULAR_VERSION "0.1.0"
#endif

namespace granular::detail {

namespace {

double peak_rss_bytes() {
  struct rusage ru {};
  getrusage(RUSAGE_SELF, &ru);
  return static_cast<double>(ru.ru_maxrss) * 1024.0;
}

}  // namespace

json Engine::timers_json() {
  json j;
  const double loop = MPI_Wtime() - wall0_;
  std::array<double, kPhases> mine = tm_.t;
  double known = 0;
  for (int q = 0; q < kOther; ++q) known += mine[q];
  mine[kOther] = std::max(0.0, loop - known);
  // the phases and the hidden comm time, reduced together: one min, max and sum over ranks
  std::array<double, kPhases + 1> mn{};
  std::copy(mine.begin(), mine.end(), mn.begin());
  mn[kPhases] = tm_.comm_hidden;
  std::array<double, kPhases + 1> mx = mn, sm = mn;
  comm::all_reduce(comm_, mn.data(), kPhases + 1, comm::Reduce::Min);
  comm::all_reduce(comm_, mx.data(), kPhases + 1, comm::Reduce::Max);
  comm::all_reduce(comm_, sm.data(), kPhases + 1, comm::Reduce::Sum);
  for (int q = 0; q <= kPhases; ++q)
    j[q < kPhases ? phase_name(q) : "comm_hidden"] = {{"min", mn[q]}, {"avg", sm[q] / size_}, {"max", mx[q]}};
  return j;
}

// The task runtime's statistics (collective): tasks run, the seconds each thread of each rank spent in them, and the
// share of block force tasks that ran on the thread that ran that block's the step before (blocks are renumbered at
// each rebuild; the first step after one is not compared).
json Engine::tasks_json() {
  std::vector<std::uint64_t> c{0, 0, 0, graph_steps_};
  std::vector<double> busy;
  for (const auto& ts : thread_slots_) {
    c[0] += ts.executed;
    c[1] += ts.same;
    c[2] += ts.compared;
    busy.push_back(ts.busy);
  }
  comm::all_reduce(comm_, c.data(), static_cast<int>(c.size()), comm::Reduce::Sum);
  const auto per_rank = comm::all_gather(comm_, busy);
  const double gmax = comm::all_reduced(comm_, graph_seconds_, comm::Reduce::Max);
  return {{"executed", c[0]},
          {"per_thread_busy_seconds", per_rank},
          {"same_thread_fraction", c[2] > 0 ? json(static_cast<double>(c[1]) / static_cast<double>(c[2])) : json(nullptr)},
          {"graph_seconds_max", gmax},
          {"graph_steps", c[3] / static_cast<std::uint64_t>(size_)},
          {"blocks_last", blocks()},
          {"block_particles", sc_.task_block},
          {"order_seed", sc_.task_order_seed}};
}

void Engine::finish(std::int64_t step, const std::string& stop_reason) {
  catch_up(step);
  const double wall = MPI_Wtime() - wall0_;
  if (sc_.snapshot && sc_.analysis) {
    Scoped s(tm_, kIO);
    double lo[3] = {0, 0, 0}, hi[3] = {sc_.L / 4, sc_.L / 4, sc_.L / 4};
    write_snapshot(comm_, out_ + "/snapshot.h5", p_, lo, hi, static_cast<double>(step) * sc_.dt);
  }
  const std::string hash = state_hash();
  if (opt_.final_hash) *opt_.final_hash = hash;
  if (opt_.final_state) {
    *opt_.final_state = p_;
    opt_.final_state->nghost = 0;
  }
  json timers = timers_json();
  const json tasks = tasks_json();
  const std::int64_t nloc = static_cast<std::int64_t>(p_.nlocal);
  const long nmin = static_cast<long>(comm::all_reduced(comm_, nloc, comm::Reduce::Min)),
             nmax = static_cast<long>(comm::all_reduced(comm_, nloc, comm::Reduce::Max)),
             nsum = static_cast<long>(comm::all_reduced(comm_, nloc, comm::Reduce::Sum));
  const double rss = peak_rss_bytes(), rss_max = comm::all_reduced(comm_, rss, comm::Reduce::Max),
               rss_sum = comm::all_reduced(comm_, rss, comm::Reduce::Sum);
  const double mo_all = comm::all_reduced(comm_, max_overlap_run_, comm::Reduce::Max);
  const auto cc = slab_.counters();
  std::uint64_t cnt_all[4] = {cc.ghost_messages, cc.ghost_bytes, cc.migrated, cc.migrate_bytes};
  comm::all_reduce(comm_, cnt_all, 4, comm::Reduce::Sum);
  double act_all[2] = {active_count_, owned_count_};
  comm::all_reduce(comm_, act_all, 2, comm::Reduce::Sum);
  if (rank_ != 0) return;

  json r;
  r["version"] = GRANULAR_VERSION;
  r["scene"] = json::parse(sc_.resolved_json);
  r["scene_source"] = sc_.source;
  r["ranks"] = size_;
  r["threads"] = threads_;
  r["placement"] = {{"cpus_per_rank_min", placement_.min_cpus}, {"ranks_sharing_cpus", placement_.ranks_short}};
  r["particles"] = sc_.particles;
  r["steps"] = step;
  r["steps_this_run"] = step - step0_;
  r["time"] = static_cast<double>(step) * sc_.dt;
  r["stop_reason"] = stop_reason;
  r["wall_seconds"] = wall;
  r["particle_steps_per_second"] =
      wall > 0 ? static_cast<double>(sc_.particles) * static_cast<double>(step - step0_) / wall : 0.0;
  r["collision_time"] = exact_.overdamped ? json(nullptr) : json(exact_.t_coll);
  r["steps_per_collision"] = exact_.t_coll / sc_.dt;
  r["restitution"] = {{"normal", exact_.normal},
                      {"tangential", exact_.tangential},
                      {"effective", exact_.effective},
                      {"normal_measured", measured_.normal},
                      {"tangential_measured", measured_.tangential},
                      {"effective_measured", measured_.effective},
                      {"normal_measured_min", measured_.normal_min},
                      {"normal_measured_max", measured_.normal_max},
                      {"overdamped", exact_.overdamped},
                      {"clamped", exact_.clamped}};
  r["error_estimate"] = {{"restitution_error", measured_.normal - exact_.normal},
                         {"effective_restitution_error", measured_.effective - exact_.effective},
                         {"max_overlap_over_R", mo_all / sc_.R},
                         {"dt", sc_.dt},
                         {"stability_limit_dt", stability_limit_dt(exact_.omega0, exact_.b)}};
  r["energy"] = {{"initial", std::isfinite(E_initial_) ? json(E_initial_) : json(nullptr)},
                 {"final", std::isfinite(E_last_) ? json(E_last_) : json(nullptr)},
                 {"elastic_initial", std::isfinite(Eel_initial_) ? json(Eel_initial_) : json(nullptr)},
                 {"elastic_final", std::isfinite(Eel_last_) ? json(Eel_last_) : json(nullptr)}};
  // kinetic + elastic: conserved by an elastic gas, so its drift is the integrator's energy error over the run
  if (E_initial_ + Eel_initial_ > 0)
    r["energy"]["total_relative_drift"] = (E_last_ + Eel_last_) / (E_initial_ + Eel_initial_) - 1.0;
  // cooling fit over the window (default: after five initial mean free times, when the lattice has melted)
  // the start temperature: the lattice's sigma, or a state file's measured one (E = d N T / 2 at t = 0)
  const double T0 = !sc_.initial_from.empty() && E_initial_ > 0
                        ? 2.0 * E_initial_ / (sc_.dim * static_cast<double>(sc_.particles))
                        : sc_.mass * sc_.sigma;
  const double omega = collision_frequency(sc_, T0);
  const double t_lo = sc_.fit_start >= 0 ? sc_.fit_start : 5.0 / omega;
  const double t_hi = sc_.fit_end > 0 ? sc_.fit_end : sc_.t_end;
  const CoolingFit fit = fit_cooling(series_t_, series_E_, t_lo, t_hi);
  json fj = {{"beta", nullptr}, {"beta_stderr", nullptr}, {"t_c", nullptr}, {"t_c_stderr", nullptr},
             {"window", {t_lo, t_hi}}, {"points", fit.points}};
  if (fit.ok) {
    fj["beta"] = fit.beta;
    fj["beta_stderr"] = fit.beta_stderr;
    fj["t_c"] = fit.t_c;
    fj["t_c_stderr"] = fit.t_c_stderr;
    fj["E_s"] = fit.E_s;
    fj["window"] = {fit.t_lo, fit.t_hi};
    // Enskog/Haff prediction from the temperature at the window start
    const double Ts = 2.0 * fit.E_s / (sc_.dim * static_cast<double>(sc_.particles));
    fj["t_c_haff"] = haff_t0(sc_, Ts);  // t0 of T = T_s / (1 + t/t0)^2: the t_c a beta = 2 fit should find
    const CoolingFit f2 = fit_cooling(series_t_, series_E_, t_lo, t_hi, 2.0);
    if (f2.ok) {
      fj["t_c_beta2"] = f2.t_c;
      fj["t_c_beta2_stderr"] = f2.t_c_stderr;
      fj["t_c_haff_beta2"] = haff_t0(sc_, 2.0 * f2.E_s / (sc_.dim * static_cast<double>(sc_.particles)));
    }
  }
  // the paper's beta is the late-stage exponent of its Eq. (1): beside the free-window fit, the log-log slope of E
  // over the last decade of the run (-> beta only once t >> t_c), and Eq. (1) fitted from t = 0 with E(0) held
  auto opt = [](double x) { return std::isfinite(x) ? json(x) : json(nullptr); };
  {
    const double te = t_hi;
    const PowerFit ld = fit_power_law(series_t_, series_E_, te / 10.0, te);
    fj["last_decade"] = {{"beta", opt(-ld.exponent)}, {"beta_stderr", opt(ld.exponent_stderr)},
                         {"window", {opt(ld.t_lo), opt(ld.t_hi)}}, {"points", ld.points}};
    json e1 = {{"beta", nullptr}, {"beta_stderr", nullptr}, {"t_c", nullptr}, {"t_c_stderr", nullptr},
               {"E0", nullptr}, {"window", {0.0, te}}, {"points", 0}};
    if (!series_t_.empty() && series_t_.front() == 0.0 && series_E_.front() > 0) {
      const CoolingFit f0 = fit_cooling(series_t_, series_E_, 0.0, te, NAN, series_E_.front());
      e1["points"] = f0.points;
      e1["E0"] = series_E_.front();
      if (f0.ok) {
        e1["beta"] = f0.beta;
        e1["beta_stderr"] = f0.beta_stderr;
        e1["t_c"] = f0.t_c;
        e1["t_c_stderr"] = f0.t_c_stderr;
        e1["window"] = {f0.t_lo, f0.t_hi};
      }
    }
    fj["eq1_from_zero"] = e1;
  }
  r["fit"] = fj;
  // growth laws of the paper's measurements, each over its own window: from analysis.growth_start, or (default)
  // from the first analysis time after the quantity was last at its noise floor, to the energy fit's end
  json growth = json::object();
  if (analyzer_ && !analysis_rows_.empty()) {
    const std::size_t off = series_t_.size() - analysis_rows_.size();
    auto col = [&](const std::string& name) {
      std::vector<double> ys;
      for (std::size_t q = 0; q < analysis_columns_.size(); ++q)
        if (analysis_columns_[q] == name)
          for (const auto& row : analysis_rows_) ys.push_back(row[q]);
      return ys;
    };
    std::vector<double> ts(series_t_.begin() + static_cast<std::ptrdiff_t>(off), series_t_.end());
    // the first time after the last sample at which above(i) fails (ts.front() if it never fails)
    auto left_floor = [&](auto above) {
      double start = ts.front();
      for (std::size_t i = 0; i < ts.size(); ++i)
        if (!above(i)) start = i + 1 < ts.size() ? ts[i + 1] : INFINITY;
      return start;
    };
    auto fit_growth = [&](const std::vector<double>& ys, double start, const char* rule, double sign) {
      const double lo = sc_.growth_start >= 0 ? sc_.growth_start : start;
      const PowerFit pf = fit_power_law(ts, ys, lo, t_hi);
      return json{{"exponent", opt(sign * pf.exponent)},
                  {"exponent_stderr", opt(pf.exponent_stderr)},
                  {"window", {opt(std::isfinite(pf.t_lo) ? pf.t_lo : lo), opt(std::isfinite(pf.t_hi) ? pf.t_hi : t_hi)}},
                  {"window_rule", sc_.growth_start >= 0 ? "analysis.growth_start" : rule},
                  {"points", pf.points}};
    };
    const std::vector<double> d2 = col("drho2"), d2x = col("drho2_excess"), lam = col("lambda"), ek = col("E_k");
    double d2start = ts.front();
    if (d2.size() == ts.size() && d2x.size() == ts.size()) {
      // the shot noise 1/n_bar is drho2 - drho2_excess; the clustered part dominates once the excess exceeds it
      d2start = left_floor([&](std::size_t i) { return d2x[i] > d2[i] - d2x[i]; });
      const char* rule = "drho2_excess > shot noise 1/n_bar";
      growth["drho2"] = fit_growth(d2, d2start, rule, 1.0);
      growth["drho2"]["shot_noise"] = d2[0] - d2x[0];
      growth["drho2_excess"] = fit_growth(d2x, d2start, rule, 1.0);
    }
    if (lam.size() == ts.size()) {
      // a noise-dominated field has the flat spectrum's lambda, set by the grid: start with drho2's window
      growth["lambda"] = fit_growth(lam, d2start, "with drho2 (the spectrum is shot noise before)", 1.0);
      growth["lambda"]["units"] = "L (lambda L = L / <K>, the wavelength of the mean wavenumber; complete shells K <= g/2)";
    }
    if (ek.size() == ts.size() && series_E_[off] > 0) {
      // E_k of uncorrelated velocities is about E / n_bar (one thermal energy per cell): the t = 0 ratio E_k/E is
      // the floor, left once the mean flow holds twice that share
      const double floor = ek[0] / series_E_[off];
      const double start = left_floor([&](std::size_t i) { return ek[i] > 2.0 * floor * series_E_[off + i]; });
      json j = fit_growth(ek, start, "E_k / E > 2 (E_k / E)(t = 0)", 1.0);
      // Eq. (2): E_k ~ t^(-D/2)
      j["D"] = j["exponent"].is_null() ? json(nullptr) : json(-2.0 * j["exponent"].get<double>());
      j["D_stderr"] = j["exponent_stderr"].is_null() ? json(nullptr) : json(2.0 * j["exponent_stderr"].get<double>());
      growth["E_k"] = j;
    }
  }
  r["growth"] = growth;
  // box counting of the last analysis time, per threshold, on the fractal grid
  json fr = nullptr;
  if (analyzer_ && analyzer_->last() && sc_.fractal) {
    const Frame& lf = *analyzer_->last();
    fr = {{"t", lf.t}, {"grid", lf.df_grid}, {"per_threshold", json::array()}};
    for (std::size_t i = 0; i < lf.df.size() && i < sc_.fractal_thresholds.size(); ++i)
      fr["per_threshold"].push_back({{"threshold", sc_.fractal_thresholds[i]},
                                     {"box_sizes", lf.df_box_sizes},
                                     {"counts", lf.df_counts[i]},
                                     {"d_f", opt(lf.df[i])},
                                     {"d_f_err", opt(lf.df_err[i])},
                                     {"fit_range", {opt(lf.df_eps_lo[i]), opt(lf.df_eps_hi[i])}}});
  }
  r["fractal"] = fr;
  r["haff"] = {{"t0_initial", haff_t0(sc_, T0)}, {"collision_frequency_initial", omega}, {"eps", eps_loss(sc_)},
               {"restitution_model", exact_.clamped ? "clamped" : "unclamped"}};
  r["timers"] = timers;
  r["rebuilds"] = rebuilds_;
  r["list_skin"] = skin_;  // the skin of the lists in use at the end (neighbor.adapt_steps)
  // awake particles (those that may touch something, see kWakeBuckets) over owned ones, averaged over the steps:
  // the share of the particles that get per-step work
  const double active_fraction = act_all[1] > 0 ? act_all[0] / act_all[1] : 0.0;
  r["active_fraction"] = active_fraction;
  r["tasks"] = tasks;
  r["balance"] = {{"rebalances", rebalances_},
                  {"by", sc_.balance_by_time ? "time" : sc_.balance_by_work ? "work" : "particles"},
                  {"layer_start", slab_.layer_start()},
                  {"load_max_over_avg_first", imbalance_first_ < 0 ? json(nullptr) : json(imbalance_first_)},
                  {"load_max_over_avg_last", imbalance_last_}};
  r["particles_per_rank"] = {{"min", nmin}, {"avg", static_cast<double>(nsum) / size_}, {"max", nmax}};
  r["memory"] = {{"peak_rss_max_bytes", rss_max}, {"peak_rss_total_bytes", rss_sum},
                 {"bytes_per_particle", rss_sum / static_cast<double>(sc_.particles)}};
  r["comm"] = {{"ghost_messages", cnt_all[0]}, {"ghost_bytes", cnt_all[1]}, {"migrated", cnt_all[2]},
               {"migrate_bytes", cnt_all[3]}};
  r["last_checkpoint"] = last_checkpoint_.empty() ? json(nullptr) : json(last_checkpoint_);
  r["restart"] = restart_note_.empty() ? json(nullptr) : json(restart_note_);
  r["state_hash"] = hash;
  write_json_atomic(out_ + "/report.json", r);

  if (opt_.quiet) return;
  progress(step, true);
  std::fprintf(stderr, "\n%-10s %10s %10s %10s %8s\n", "phase", "min (s)", "avg (s)", "max (s)", "%total");
  double tot = 0;
  for (int q = 0; q < kPhases; ++q) tot += timers[phase_name(q)]["avg"].get<double>();
  for (int q = 0; q < kPhases; ++q) {
    const auto& t = timers[phase_name(q)];
    std::fprintf(stderr, "%-10s %10.3f %10.3f %10.3f %7.1f%%\n", phase_name(q), t["min"].get<double>(),
                 t["avg"].get<double>(), t["max"].get<double>(), tot > 0 ? 100.0 * t["avg"].get<double>() / tot : 0.0);
  }
  std::fprintf(stderr,
               "ghost refresh overlapped with interior forces: %.3f s (avg over ranks); exposed comm wait is in 'comm'\n"
               "particles per rank: min %ld avg %.1f max %ld; neighbour rebuilds: %lld; awake: %.1f%%\n"
               "%lld particles, %lld steps in %.2f s: %.4g particle-steps/s on %d rank(s) x %d thread(s)\n",
               timers["comm_hidden"]["avg"].get<double>(), nmin, static_cast<double>(nsum) / size_, nmax,
               static_cast<long long>(rebuilds_), 100.0 * active_fraction, static_cast<long long>(sc_.particles),
               static_cast<long long>(step - step0_), wall, r["particle_steps_per_second"].get<double>(), size_, threads_);
  {
    // the task line: tasks run, per-thread busy seconds of the slowest and fastest thread of all ranks over the
    // step graphs' wall time, and how often a block's force task stayed on its thread
    double bmin = INFINITY, bmax = 0;
    for (const auto& rk : tasks["per_thread_busy_seconds"])
      for (const auto& b : rk) bmin = std::min(bmin, b.get<double>()), bmax = std::max(bmax, b.get<double>());
    const double g = tasks["graph_seconds_max"].get<double>();
    std::fprintf(stderr,
                 "tasks: %llu run in %llu step graphs (%.3f s), %d blocks of ~%lld particles; busy per thread %.3f-%.3f "
                 "s (%.0f-%.0f%% of the graphs); same thread as the step before: %s\n",
                 static_cast<unsigned long long>(tasks["executed"].get<std::uint64_t>()),
                 static_cast<unsigned long long>(tasks["graph_steps"].get<std::uint64_t>()), g, blocks(),
                 static_cast<long long>(sc_.task_block), bmin, bmax, g > 0 ? 100 * bmin / g : 0.0,
                 g > 0 ? 100 * bmax / g : 0.0,
                 tasks["same_thread_fraction"].is_null()
                     ? "-"
                     : fmt::format("{:.1f}%", 100 * tasks["same_thread_fraction"].get<double>()).c_str());
  }
  if (fit.ok)
    std::fprintf(stderr, "energy fit over t in [%.3g, %.3g]: beta = %.3f +- %.3f, t_c = %.4g +- %.2g\n", fit.t_lo,
                 fit.t_hi, fit.beta, fit.beta_stderr, fit.t_c, fit.t_c_stderr);
  std::fprintf(stderr, "restitution r_n: exact %.4f, measured %.4f (error %.2g at dt = %g); max overlap %.3g R\n",
               exact_.normal, measured_.normal, measured_.normal - exact_.normal, sc_.dt, mo_all / sc_.R);
  std::fprintf(stderr, "report: %s/report.json  series: %s/series.csv  state_hash %s  (stopped by %s)\n", out_.c_str(),
               out_.c_str(), hash.c_str(), stop_reason.c_str());
}

}  // namespace granular::detail
