#include "app/converge.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fmt/core.h>
#include <fstream>
#include <nlohmann/json.hpp>

#include "app/scene.hpp"
#include "app/simulation.hpp"
#include "io/report.hpp"
#include "kernels/errors.hpp"
#include "kernels/restitution.hpp"

namespace granular {

namespace {

nlohmann::json read_json(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw IOError(path + ": cannot read");
  return nlohmann::json::parse(in);
}

// a column of a run's series.csv, by name
std::vector<double> series_col(const std::string& dir, const std::string& name) {
  std::vector<std::string> cols;
  std::vector<std::vector<double>> rows;
  if (!read_series(dir + "/series.csv", cols, rows)) throw IOError(dir + "/series.csv: cannot read");
  std::vector<double> out;
  for (std::size_t c = 0; c < cols.size(); ++c)
    if (cols[c] == name)
      for (const auto& r : rows) out.push_back(r[c]);
  if (out.empty()) throw IOError(dir + "/series.csv: no column " + name);
  return out;
}
std::vector<double> energies(const std::string& dir) { return series_col(dir, "E"); }

double max_rel_diff(const std::vector<double>& a, const std::vector<double>& b) {
  double m = 0;
  for (std::size_t i = 1; i < std::min(a.size(), b.size()); ++i) m = std::max(m, std::fabs(a[i] - b[i]) / std::fabs(b[i]));
  return m;
}

// least-squares slope of log|err| against log dt over the finite, non-zero points
double order(const std::vector<double>& dt, const std::vector<double>& err, std::size_t skip_last) {
  double sx = 0, sy = 0, sxx = 0, sxy = 0;
  int n = 0;
  for (std::size_t i = 0; i + skip_last < dt.size(); ++i) {
    if (!(std::fabs(err[i]) > 0) || !std::isfinite(err[i])) continue;
    const double x = std::log(dt[i]), y = std::log(std::fabs(err[i]));
    sx += x;
    sy += y;
    sxx += x * x;
    sxy += x * y;
    ++n;
  }
  if (n < 2) return NAN;
  return (n * sxy - sx * sy) / (n * sxx - sx * sx);
}

}  // namespace

int run_converge(MPI_Comm comm, const ConvergeOptions& opt) {
  int rank = 0;
  MPI_Comm_rank(comm, &rank);
  if (opt.levels < 5) throw InputError("--levels must be at least 5, got " + std::to_string(opt.levels));
  const Scene base = load_scene(opt.scene_file, opt.sets);
  const ExactRestitution ex = base.exact();
  const std::string out = opt.out_dir.empty() ? base.out_dir + "/converge" : opt.out_dir;
  const double window = opt.t_window > 0 ? opt.t_window : std::max(0.2, 20.0 * ex.t_coll);
  // the ladder: from 4x the scene's dt (kept below the stability limit) down by halves
  double dt0 = 4.0 * base.dt;
  const double limit = stability_limit_dt(ex.omega0, ex.b);
  while (dt0 >= 0.9 * limit) dt0 *= 0.5;
  std::vector<double> dts;
  for (int k = 0; k < opt.levels; ++k) dts.push_back(dt0 / std::pow(2.0, k));

  auto run_one = [&](const std::string& dir, double dt, bool elastic, std::uint64_t seed_shift) {
    RunOptions ro;
    ro.scene_file = opt.scene_file;
    ro.sets = opt.sets;
    ro.sets.push_back(fmt::format("run.dt={:.17g}", dt));
    ro.sets.push_back(fmt::format("run.t_end={:.17g}", window));
    ro.sets.push_back("run.steps=0");
    ro.sets.push_back("analysis.enabled=false");
    ro.sets.push_back("analysis.spacing=\"linear\"");
    ro.sets.push_back("analysis.samples=20");
    ro.sets.push_back("output.checkpoint_at_end=false");
    ro.sets.push_back("output.checkpoint_every=0.0");
    if (elastic) {
      ro.sets.push_back("contact.restitution=-1.0");
      ro.sets.push_back("contact.normal_damping=0.0");
      ro.sets.push_back("contact.tangential_damping=0.0");
    }
    if (seed_shift) ro.sets.push_back(fmt::format("initial.seed={}", base.seed + seed_shift));
    ro.out_dir = dir;
    ro.overwrite = true;  // the ladder's own subfolders, written again by every converge run
    ro.quiet = true;
    run_simulation(comm, ro);
  };
  // a restitution given in the scene would clash with the explicit dampings of the elastic variant
  struct Row {
    double dt, spc, rest_err, energy_err, obs_err, overlap, wall_per_time, rest_half, rest_trap;
  };
  std::vector<Row> rows;
  std::vector<std::vector<double>> Es;
  for (std::size_t k = 0; k < dts.size(); ++k) {
    const double dt = dts[k];
    const std::string d = fmt::format("{}/dt_{}", out, k);
    run_one(d, dt, false, 0);
    const auto rep = read_json(d + "/report.json");
    Es.push_back(energies(d));
    std::vector<std::string> sets_el = opt.sets;
    double energy_err = NAN;
    if (!base.restitution_given) {
      run_one(d + "_elastic", dt, true, 0);
      const auto el = read_json(d + "_elastic/report.json");
      // total (kinetic + elastic contact) energy: what an elastic gas conserves
      const auto Ek = series_col(d + "_elastic", "E"), Eel = series_col(d + "_elastic", "E_el");
      energy_err = (Ek.back() + Eel.back() - Ek.front() - Eel.front()) / Ek.front();
    }
    // the scene's own scheme, and both schemes side by side (binary collisions: cheap)
    Scene at = base;
    at.dt = dt;
    const double phases = std::max(base.restitution_phases, 64);
    const MeasuredRestitution m = measure_restitution(at.law(), base.dim, dt, static_cast<int>(phases), 1);
    at.trapezoidal = false;
    const double half = measure_restitution(at.law(), base.dim, dt, static_cast<int>(phases), 1).normal - ex.normal;
    at.trapezoidal = true;
    const double trap = measure_restitution(at.law(), base.dim, dt, static_cast<int>(phases), 1).normal - ex.normal;
    rows.push_back({dt, ex.t_coll / dt, m.normal - ex.normal, energy_err, NAN,
                    rep["error_estimate"]["max_overlap_over_R"].get<double>(), rep["wall_seconds"].get<double>() / window,
                    half, trap});
  }
  // statistical noise of E(t): the finest run against the finest run with another seed
  run_one(out + "/noise", dts.back(), false, 1);
  const double noise = max_rel_diff(energies(out + "/noise"), Es.back());
  for (std::size_t k = 0; k < rows.size(); ++k) rows[k].obs_err = max_rel_diff(Es[k], Es.back());
  std::vector<double> vdt, vr, ve, vo, vh, vt;
  for (const auto& r : rows) {
    vdt.push_back(r.dt);
    vr.push_back(r.rest_err);
    ve.push_back(r.energy_err);
    vo.push_back(r.obs_err);
    vh.push_back(r.rest_half);
    vt.push_back(r.rest_trap);
  }
  const double o_rest = order(vdt, vr, 0), o_en = order(vdt, ve, 0), o_obs = order(vdt, vo, 1);
  const double o_half = order(vdt, vh, 0), o_trap = order(vdt, vt, 0);
  if (rank == 0) {
    std::FILE* f = std::fopen((out + "/converge.csv").c_str(), "w");
    if (!f) throw IOError(out + "/converge.csv: cannot write");
    std::fprintf(f, "dt,steps_per_collision,restitution_error,energy_error,observable_error,observable_noise,max_overlap,"
                    "wall_seconds_per_time,restitution_error_half_step,restitution_error_trapezoidal\n");
    for (const auto& r : rows)
      std::fprintf(f, "%.10g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g\n", r.dt, r.spc, r.rest_err, r.energy_err,
                   r.obs_err, noise, r.overlap, r.wall_per_time, r.rest_half, r.rest_trap);
    std::fclose(f);
    nlohmann::json j = {{"orders",
                         {{"restitution_error", o_rest}, {"energy_error", std::isfinite(o_en) ? nlohmann::json(o_en) : nullptr},
                          {"observable_error", std::isfinite(o_obs) ? nlohmann::json(o_obs) : nullptr},
                          {"restitution_error_half_step", o_half},
                          {"restitution_error_trapezoidal", o_trap}}},
                        {"scheme", base.trapezoidal ? "trapezoidal" : "half_step"},
                        {"observable_noise", noise},
                        {"window", window},
                        {"exact_normal_restitution", ex.normal}};
    write_json_atomic(out + "/converge.json", j);
    std::fprintf(stderr, "%12s %8s %14s %14s %14s %10s %12s\n", "dt", "steps/c", "restit_err", "energy_err", "obs_err",
                 "overlap/R", "wall/time");
    for (const auto& r : rows)
      std::fprintf(stderr, "%12.4g %8.1f %14.4g %14.4g %14.4g %10.4g %12.4g\n", r.dt, r.spc, r.rest_err, r.energy_err,
                   r.obs_err, r.overlap, r.wall_per_time);
    std::fprintf(stderr,
                 "observed orders: restitution %.2f (half-step %.2f, trapezoidal %.2f), energy %.2f, observable %.2f "
                 "(noise level %.2g)\n",
                 o_rest, o_half, o_trap, o_en, o_obs, noise);
    std::fprintf(stderr, "wrote %s/converge.csv and converge.json\n", out.c_str());
#ifdef GRANULAR_PLOT_CONVERGE
    const std::string cmd = fmt::format("{} {} {}/converge.csv > /dev/null 2>&1", GRANULAR_PYTHON_EXE,
                                        GRANULAR_PLOT_CONVERGE, out);
    if (std::system(cmd.c_str()) == 0) std::fprintf(stderr, "plot: %s/converge.png\n", out.c_str());
#endif
  }
  return 0;
}

}  // namespace granular
