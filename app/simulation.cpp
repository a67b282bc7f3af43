// The run's entry points: run_simulation (a fresh run, or a restart from a checkpoint or a folder of them, with its
// checks, then the engine), the stop-signal handlers and flag, and `granular info`'s derived quantities.
#include "app/simulation.hpp"

#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fmt/core.h>
#include <nlohmann/json.hpp>

#include "app/admission.hpp"
#include "app/engine.hpp"
#include "app/haff.hpp"
#include "app/stop_signal.hpp"
#include "io/checkpoint.hpp"
#include "io/outdir.hpp"
#include "kernels/errors.hpp"
#include "kernels/restitution.hpp"

namespace granular {

namespace detail {

volatile std::sig_atomic_t g_signal = 0;

// Collective: whether a stop signal reached any rank before the first step. Then nothing of the run's state
// exists to checkpoint and nothing has been written but the folder and its lock, so the run just ends (exit 0)
// and says so; the input (scene, checkpoint) is only ever read.
bool stopped_before_start(MPI_Comm comm, const char* during) {
  const int any = comm::all_reduced(comm, static_cast<int>(g_signal), comm::Reduce::Max);
  if (!any) return false;
  int rank = 0;
  MPI_Comm_rank(comm, &rank);
  if (rank == 0)
    std::fprintf(stderr, "stopped by %s before the run started (during %s): no step taken, nothing written\n",
                 any == SIGTERM ? "SIGTERM" : any == SIGUSR1 ? "SIGUSR1" : "a signal", during);
  return true;
}

}  // namespace detail

namespace {

using detail::g_signal;
using json = nlohmann::json;

extern "C" void on_signal(int s) { g_signal = s; }

// Physics fields compared on restart.
std::vector<std::pair<std::string, std::string>> physics_diff(const Scene& a, const Scene& b) {
  std::vector<std::pair<std::string, std::string>> d;
  auto cmp = [&](const char* key, double x, double y) {
    if (x != y) d.emplace_back(key, fmt::format("{:g} -> {:g}", x, y));
  };
  cmp("system.dimension", a.dim, b.dim);
  cmp("system.particles", static_cast<double>(a.particles), static_cast<double>(b.particles));
  cmp("system.box", a.L, b.L);
  cmp("system.radius", a.R, b.R);
  cmp("system.mass", a.mass, b.mass);
  cmp("contact.stiffness", a.Y, b.Y);
  cmp("contact.normal_damping", a.gamma, b.gamma);
  cmp("contact.tangential_damping", a.gamma_s, b.gamma_s);
  cmp("contact.clamp", a.clamp, b.clamp);
  cmp("run.dt", a.dt, b.dt);
  cmp("contact.damping (trapezoidal)", a.trapezoidal, b.trapezoidal);
  if (a.convention != b.convention) d.emplace_back("contact.convention", a.convention + " -> " + b.convention);
  return d;
}

}  // namespace

using detail::collision_frequency;
using detail::Engine;
using detail::RestartState;
using detail::haff_t0;
using detail::stopped_before_start;

void install_stop_handlers() {
  std::signal(SIGTERM, on_signal);
  std::signal(SIGUSR1, on_signal);
}

int run_simulation(MPI_Comm comm, const RunOptions& opt) {
  install_stop_handlers();  // main installs them before parsing; again here for embedders and the tests
  struct ClearSignal {      // a signal ends this run only (the tests run several in one process)
    ~ClearSignal() { g_signal = 0; }
  } clear_signal;
  int rank = 0;
  MPI_Comm_rank(comm, &rank);
  if (opt.restart.empty()) {
    Scene sc = load_scene(opt.scene_file, opt.sets);
    if (stopped_before_start(comm, "the scene's parse")) return kExitOk;
    const std::string out = opt.out_dir.empty() ? sc.out_dir : opt.out_dir;
    if (out.empty()) throw InputError(sc.source + ": output.dir is empty: give an output folder with --out DIR");
    admit_memory(comm, sc);
    FolderClaim claim;
    claim.dir = out;
    claim.overwrite = opt.overwrite;
    const OutputLock lock = claim_output_folder(comm, claim);
    Engine e(comm, sc, opt);
    return e.run();
  }
  // restart: the scene is the checkpoint's own, with the --set overrides
  if (!opt.scene_file.empty())
    throw InputError("--restart " + opt.restart + ": the scene comes from the checkpoint, so " + opt.scene_file +
                     " would not be read; give changes as --set SECTION.KEY=VALUE");
  std::string path = opt.restart;
  Particles p;
  CheckpointMeta meta;
  std::vector<std::string> bad;
  if (std::filesystem::is_directory(path)) {
    // a folder: its newest checkpoint that passes every check; a newer one that fails is named and skipped
    auto all = list_checkpoints(path);
    if (all.empty()) all = list_checkpoints(path + "/checkpoints");
    if (all.empty()) throw InputError("--restart " + path + ": no checkpoint_<step>.h5 in this folder");
    std::string first_problem;
    path.clear();
    for (auto it = all.rbegin(); it != all.rend() && path.empty(); ++it) {
      try {
        meta = read_checkpoint(comm, it->second, p);
        path = it->second;
      } catch (const Error& e) {
        if (e.code != kExitInput) throw;
        if (first_problem.empty()) first_problem = e.what();
        bad.push_back(it->second);
        if (rank == 0) std::fprintf(stderr, "warning: %s; skipped, trying the next older checkpoint\n", e.what());
      }
    }
    if (path.empty())
      throw InputError("--restart " + opt.restart + ": no checkpoint here passes its checks (newest: " +
                       first_problem + ")");
    if (!bad.empty() && rank == 0)
      std::fprintf(stderr, "warning: restarting from %s, the newest valid checkpoint\n", path.c_str());
  } else {
    meta = read_checkpoint(comm, path, p);
  }
  if (stopped_before_start(comm, "the checkpoint's read")) return kExitOk;
  for (const auto& set : opt.sets) {  // before the scene resolves them (a new N would first clash with the box)
    const std::string key = set.substr(0, set.find('='));
    if (key == "system.particles" || key == "system.dimension")
      throw InputError(fmt::format("--restart {}: {} comes from the checkpoint ({} particles in {}D) and cannot "
                                   "change on restart; drop --set {}",
                                   path, key, meta.particles, meta.dim, set.size() > 60 ? key : set));
  }
  Scene old = load_scene_text(meta.scene_toml, path, {});
  Scene sc = load_scene_text(meta.scene_toml, path, opt.sets);
  if (meta.particles != sc.particles || meta.dim != sc.dim)
    throw InputError(fmt::format("--restart {}: the checkpoint holds {} particles in {}D, its scene {} in {}D",
                                 path, meta.particles, meta.dim, sc.particles, sc.dim));
  const auto diff = physics_diff(old, sc);
  std::string note = "restarted from " + path + " at step " + std::to_string(meta.step);
  if (!diff.empty()) {
    std::string what;
    for (const auto& [k, v] : diff) what += (what.empty() ? "" : ", ") + k + " " + v;
    if (!opt.allow_physics_change)
      throw InputError("--restart " + path + ": the --set options change the physics (" + what +
                       "); add --allow-physics-change to do it anyway");
    note += "; physics changed on restart: " + what;
  }
  if (meta.step >= sc.steps)
    throw InputError(fmt::format("--restart {}: the checkpoint is at t = {:g}, already at or past run.t_end = {:g}; "
                                 "extend it with --set run.t_end=...",
                                 path, meta.time, sc.t_end));
  // without --out a restart continues in the folder of the run it continues (DIR of DIR/checkpoints/...), so that
  // `--restart DIR` alone extends that run; a checkpoint from elsewhere goes to the scene's output.dir
  const std::filesystem::path from_dir = std::filesystem::path(path).parent_path();
  std::string out = opt.out_dir;
  if (out.empty() && from_dir.filename() == "checkpoints")
    out = from_dir.parent_path().empty() ? std::string(".") : from_dir.parent_path().string();
  if (out.empty()) out = sc.out_dir;
  if (out.empty()) throw InputError(path + ": output.dir is empty: give an output folder with --out DIR");
  FolderClaim claim;
  claim.dir = out;
  claim.overwrite = opt.overwrite;
  claim.restart_from = path;
  claim.restart_step = meta.step;
  claim.ignore = bad;
  admit_memory(comm, sc);
  const OutputLock lock = claim_output_folder(comm, claim);
  RunOptions in_folder = opt;
  in_folder.out_dir = out;
  RestartState rs;
  rs.particles = std::move(p);
  rs.step = meta.step;
  rs.rebuilds = meta.rebuilds;
  rs.note = note;
  Engine e(comm, sc, in_folder, std::move(rs));
  return e.run();
}

std::string scene_info_json(const Scene& sc, int ranks, int threads, bool measure) {
  json j;
  const ExactRestitution ex = sc.exact();
  j["source"] = sc.source;
  j["dimension"] = sc.dim;
  j["particles"] = sc.particles;
  j["box"] = sc.L;
  j["volume_fraction"] = sc.alpha;
  j["convention"] = sc.convention;
  j["damping_scheme"] = sc.trapezoidal ? "trapezoidal" : "half_step";
  j["stiffness"] = sc.Y;
  j["normal_damping"] = sc.gamma;
  j["tangential_damping"] = sc.gamma_s;
  j["restitution"] = {{"normal", ex.normal}, {"tangential", ex.tangential}, {"effective", ex.effective},
                      {"overdamped", ex.overdamped}, {"critical_normal_damping", ex.critical_gamma}};
  if (measure) {
    const MeasuredRestitution m = measure_restitution(sc.law(), sc.dim, sc.dt, sc.restitution_phases, 4);
    j["restitution"]["normal_measured"] = m.normal;
    j["restitution"]["tangential_measured"] = m.tangential;
    j["restitution"]["effective_measured"] = m.effective;
    j["restitution"]["normal_measured_spread"] = {m.normal_min, m.normal_max};
  }
  j["collision_time"] = ex.overdamped ? json(nullptr) : json(ex.t_coll);
  j["steps_per_collision"] = ex.t_coll / sc.dt;
  j["dt"] = sc.dt;
  j["stability_limit_dt"] = stability_limit_dt(ex.omega0, ex.b);
  j["t_end"] = sc.t_end;
  j["steps"] = sc.steps;
  const double T0 = sc.mass * sc.sigma;
  j["collision_frequency_initial"] = collision_frequency(sc, T0);
  j["mean_free_time_initial"] = 1.0 / collision_frequency(sc, T0);
  j["haff_t0_initial"] = haff_t0(sc, T0);
  const double cutoff = 2.0 * sc.R + sc.skin;
  const int layers = static_cast<int>(std::floor(sc.L / cutoff));
  j["slab_layers"] = layers;
  j["max_ranks"] = layers;
  const MemoryEstimate mem = memory_estimate(sc, ranks);
  j["memory_estimate_bytes"] = mem.total_bytes;
  j["memory_estimate_bytes_per_particle"] = mem.bytes_per_particle;
  // run time from the throughput measured on this project's 2-core machine (bench/RESULTS.md)
  // (bench/RESULTS.md 2026-12-13: 8e7 on one core for the first 2000 steps of the default scene; 5e7 allows for
  // analysis, output and denser late-time states)
  constexpr double kParticleStepsPerCoreSecond = 5e7;
  const double est = static_cast<double>(sc.particles) * static_cast<double>(sc.steps) /
                     (kParticleStepsPerCoreSecond * ranks * threads);
  j["estimated_run_seconds"] = est;
  j["ranks"] = ranks;
  j["threads"] = threads;
  return j.dump(2);
}

}  // namespace granular
