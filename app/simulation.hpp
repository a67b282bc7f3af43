// The run: one step loop with named, timed phases (LAMMPS's Verlet::run):
//   integrate (half kick + drift) -> decide rebuild (one Allreduce) -> migrate + sort + ghosts + lists, or
//   ghost refresh in flight -> force (interior while in flight, boundary after) -> integrate (half kick)
//   -> analyse -> output.
#pragma once
#include <mpi.h>

#include <cstdint>
#include <string>
#include <vector>

#include "app/scene.hpp"
#include "kernels/particles.hpp"

namespace granular {

// Test hooks: deterministic stand-ins for events a test cannot time (a signal, a slow core, a failing or slow
// checkpoint write). A production run leaves them at their defaults; granular sets them from --test-hook and
// GRANULAR_TEST_HOOKS (app/main.cpp).
struct TestHooks {
  std::int64_t signal_at_step = -1;         // >= 0: rank 0 acts as if SIGUSR1 arrived at this step
  int slow_rank = -1;                       // >= 0: this rank's measure for balance.by = time is scaled by slow_factor
  double slow_factor = 1;
  bool verbose_balance = false;             // rank 0 prints each rebalance (unless quiet)
  bool fail_checkpoint_write = false;       // every checkpoint write throws IOError half-way
  double stall_checkpoint_write_seconds = 0;  // every checkpoint write holds this long half-way
  bool wake_all = false;                    // no particle sleeps: every one is awake at every step (the same bits)
};

struct RunOptions {
  std::string scene_file;          // empty: the embedded default
  std::vector<std::string> sets;   // --set overrides
  std::string out_dir;             // --out (overrides output.dir)
  std::string restart;             // --restart CHECKPOINT.h5 (or a folder: its newest checkpoint)
  bool allow_physics_change = false;
  bool overwrite = false;          // --overwrite: a fresh run may replace the results in its folder
  bool quiet = false;              // no progress lines (tests)
  TestHooks hooks;
  // For tests and embedding: when set, receive this rank's final owned particles and the state hash.
  Particles* final_state = nullptr;
  std::string* final_hash = nullptr;
};

// SIGTERM and SIGUSR1 set the flag the run checks at startup and every step (then it checkpoints and exits 0).
// main calls it first, so that a signal during the parse or a checkpoint read ends the run cleanly as well.
void install_stop_handlers();

// Runs a scene (collective). Returns the exit status of the contract; throws granular::Error on failure.
int run_simulation(MPI_Comm comm, const RunOptions& opt);

// Derived quantities of `granular info` as JSON text (collective only in that it is called on every rank).
std::string scene_info_json(const Scene& sc, int ranks, int threads, bool measure);

}  // namespace granular
