// granular: the command line (CLI11). A thin main over the library that the tests and benchmarks link too.
#include <mpi.h>
#include <omp.h>

#include <CLI/CLI.hpp>
#include <malloc.h>
#include <algorithm>
#include <cerrno>
#include <climits>
#include <cmath>
#include <csignal>
#include <cstdint>
#include <cstdlib>
#include <new>
#include <cstdio>
#include <iostream>
#include <string>
#include <vector>
#include <nlohmann/json.hpp>

#include "app/converge.hpp"
#include "comm/runtime.hpp"
#include "app/scene.hpp"
#include "app/simulation.hpp"
#include "kernels/errors.hpp"

namespace {

using granular::comm::finish_error;

// CLI11 echoes the offending argument: a long one is cut, word by word, to 60 characters and "...".
std::string clip_words(const std::string& msg) {
  std::string out, word;
  auto flush = [&] {
    out += word.size() <= 60 ? word : word.substr(0, 60) + "...";
    word.clear();
  };
  for (char c : msg) {
    if (c == ' ') {
      flush();
      out += c;
    } else {
      word += c;
    }
  }
  flush();
  return out;
}

constexpr const char* kHookKeys =
    "signal_at_step=STEP, slow_rank=RANK:FACTOR, verbose_balance=BOOL, fail_checkpoint_write=BOOL, "
    "stall_checkpoint_write=SECONDS, wake_all=BOOL";

// One test hook, "KEY=VALUE", into h; `from` (the flag or the variable) and the entry name a bad one, which is an
// InputError.
void apply_test_hook(granular::TestHooks& h, const std::string& entry, const std::string& from) {
  const auto bad = [&](const std::string& why) {
    throw granular::InputError(from + " '" + entry + "': " + why);
  };
  const auto eq = entry.find('=');
  if (eq == std::string::npos || eq == 0) bad(std::string("expected KEY=VALUE (keys: ") + kHookKeys + ")");
  const std::string key = entry.substr(0, eq), val = entry.substr(eq + 1);
  const auto integer = [&](const std::string& t, long long lo, long long hi, const std::string& what) {
    errno = 0;
    char* end = nullptr;
    const long long v = std::strtoll(t.c_str(), &end, 10);
    if (t.empty() || t[0] == ' ' || *end != '\0' || errno == ERANGE || v < lo || v > hi) bad(key + " must be " + what);
    return v;
  };
  const auto number = [&](const std::string& t, bool zero_ok, const std::string& what) {
    errno = 0;
    char* end = nullptr;
    const double v = std::strtod(t.c_str(), &end);
    const bool ok = !t.empty() && t[0] != ' ' && *end == '\0' && errno != ERANGE && std::isfinite(v) && v >= 0;
    if (!ok || (v == 0 && !zero_ok)) bad(key + " must be " + what);
    return v;
  };
  const auto boolean = [&] {
    if (val == "1" || val == "true") return true;
    if (val != "0" && val != "false") bad(key + " must be true, false, 1 or 0");
    return false;
  };
  if (key == "signal_at_step") {
    h.signal_at_step = integer(val, 0, INT64_MAX, "a step >= 0");
  } else if (key == "slow_rank") {
    const auto colon = val.find(':');
    if (colon == std::string::npos) bad("slow_rank must be RANK:FACTOR");
    h.slow_rank = static_cast<int>(integer(val.substr(0, colon), 0, INT_MAX, "RANK:FACTOR with a rank >= 0"));
    h.slow_factor = number(val.substr(colon + 1), false, "RANK:FACTOR with a factor > 0");
  } else if (key == "verbose_balance") {
    h.verbose_balance = boolean();
  } else if (key == "fail_checkpoint_write") {
    h.fail_checkpoint_write = boolean();
  } else if (key == "stall_checkpoint_write") {
    h.stall_checkpoint_write_seconds = number(val, true, "a number of seconds >= 0");
  } else if (key == "wake_all") {
    h.wake_all = boolean();
  } else {
    bad("unknown key " + key + " (keys: " + kHookKeys + ")");
  }
}

}  // namespace

int main(int argc, char** argv) {
  // A rebuild frees and reallocates its scratch (the partition's list copies, the build's per-thread buffers) every
  // few dozen steps; with glibc's defaults those large blocks go back to the kernel and each reuse pays its page
  // faults again, which threads of one process take in turn. Keeping freed memory in the heap halves those faults
  // and costs no peak memory (glibc's dynamic threshold keeps most large blocks anyway); mapping every large
  // block instead would give back memory between rebuilds at a large cost in time (bench/RESULTS.md).
  mallopt(M_MMAP_THRESHOLD, 1 << 30);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
  granular::install_stop_handlers();  // from the first instant: a stop during startup ends the run with exit 0
  const granular::comm::Process proc = granular::comm::start(&argc, &argv);
  const int rank = proc.rank, size = proc.size;
  if (!proc.serialized && omp_get_max_threads() > 1)
    return finish_error(granular::kExitInput,
                        "the MPI library provides no MPI_THREAD_SERIALIZED support; run with OMP_NUM_THREADS=1");

  CLI::App app{"granular: hybrid MPI+OpenMP simulation of freely cooling granular gases and their clustering"};
  app.set_version_flag("--version", std::string("granular ") + GRANULAR_VERSION);
  app.require_subcommand(0, 1);
  bool help_keys = false;
  app.add_flag("--help-keys", help_keys, "list every scene key with its default");

  granular::RunOptions ro;
  auto* run = app.add_subcommand("run", "run a scene (default: the embedded paper scene)");
  run->add_option("scene", ro.scene_file, "scene file (TOML)");
  run->add_option("--set", ro.sets, "override a scene key: SECTION.KEY=VALUE (repeatable)");
  run->add_option("--out", ro.out_dir, "output folder (overrides output.dir)")
      ->check(CLI::Validator([](std::string& v) { return v.empty() ? std::string("must not be empty") : std::string(); },
                             "DIR", "non-empty"));
  run->add_flag("--overwrite", ro.overwrite, "replace the results of another run in the output folder");
  run->add_option("--restart", ro.restart, "continue from a checkpoint file (or the newest in a folder)");
  run->add_flag("--allow-physics-change", ro.allow_physics_change, "let --set change the physics on restart");
  run->add_flag("--quiet", ro.quiet, "no progress lines or summary");
  std::vector<std::string> test_hooks;
  run->add_option("--test-hook", test_hooks,
                  std::string("a test hook (repeatable; also GRANULAR_TEST_HOOKS=KEY=VALUE,...): ") + kHookKeys +
                      ". Testing aids, not for production runs")
      ->type_name("KEY=VALUE")
      ->group("Testing");

  std::string info_scene;
  std::vector<std::string> info_sets;
  bool info_json = false, info_no_measure = false;
  auto* info = app.add_subcommand("info", "print the derived quantities of a scene without running it");
  info->add_option("scene", info_scene, "scene file (TOML)");
  info->add_option("--set", info_sets, "override a scene key: SECTION.KEY=VALUE (repeatable)");
  info->add_flag("--json", info_json, "print JSON");
  info->add_flag("--no-measure", info_no_measure, "skip the binary-collision restitution calibration");

  granular::ConvergeOptions co;
  auto* conv = app.add_subcommand("converge", "error against run time over a ladder of time steps");
  conv->add_option("scene", co.scene_file, "scene file (TOML)");
  conv->add_option("--set", co.sets, "override a scene key: SECTION.KEY=VALUE (repeatable)");
  conv->add_option("--out", co.out_dir, "output folder (default: output.dir of the scene + /converge)");
  conv->add_option("--levels", co.levels, "number of time steps in the ladder (>= 5; each halves dt)");
  conv->add_option("--t-window", co.t_window, "simulated time of each ladder run");

  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    if (rank == 0) app.exit(e);
    return granular::comm::finish(0);
  } catch (const CLI::CallForVersion& e) {
    if (rank == 0) app.exit(e);
    return granular::comm::finish(0);
  } catch (const CLI::ParseError& e) {
    return finish_error(granular::kExitInput, clip_words(e.what()) + " (see granular --help)");
  }
  if (!*run) {  // the other commands keep the default action of SIGTERM and SIGUSR1
    std::signal(SIGTERM, SIG_DFL);
    std::signal(SIGUSR1, SIG_DFL);
  }
  try {
    if (help_keys) {
      if (rank == 0) std::printf("Scene keys (section.key = default    meaning):\n%s", granular::scene_key_help().c_str());
    } else if (*run) {
      // the hooks of the environment (for runs started by job scripts), then those of the command line
      if (const char* e = std::getenv("GRANULAR_TEST_HOOKS"); e && *e) {
        const std::string all = e;
        std::size_t b = 0;
        while (true) {
          const std::size_t c = std::min(all.find(',', b), all.size());
          apply_test_hook(ro.hooks, all.substr(b, c - b), "GRANULAR_TEST_HOOKS");
          if (c == all.size()) break;
          b = c + 1;
        }
      }
      for (const auto& h : test_hooks) apply_test_hook(ro.hooks, h, "--test-hook");
      const int rc = granular::run_simulation(MPI_COMM_WORLD, ro);
      return granular::comm::finish(rc);
    } else if (*info) {
      const granular::Scene sc = granular::load_scene(info_scene, info_sets);
      const std::string js = granular::scene_info_json(sc, size, omp_get_max_threads(), !info_no_measure);
      if (rank == 0) {
        if (info_json) {
          std::printf("%s\n", js.c_str());
        } else {
          const auto j = nlohmann::json::parse(js);
          for (const auto& [k, v] : j.items()) std::printf("%-36s %s\n", k.c_str(), v.dump().c_str());
        }
      }
    } else if (*conv) {
      const int rc = granular::run_converge(MPI_COMM_WORLD, co);
      return granular::comm::finish(rc);
    } else {
      if (rank == 0) std::printf("%s", app.help().c_str());
    }
  } catch (const granular::Error& e) {
    return finish_error(e.code, e.what());
  } catch (const std::bad_alloc&) {
    return finish_error(granular::kExitInput,
                        "out of memory: a rank could not allocate what the run needs (the admission's estimate was "
                        "short); use fewer particles per rank (more ranks or nodes)");
  } catch (const std::exception& e) {
    return finish_error(granular::kExitIO, std::string("internal: ") + e.what());
  }
  return granular::comm::finish(0);
}
