// The run: one step loop with named, timed phases (LAMMPS's Verlet::run):
//   integrate (half kick + drift) -> decide rebuild (one Allreduce) -> migrate + sort + ghosts + lists, or
//   ghost refresh in flight -> force (interior while in flight, boundary after) -> integrate (half kick)
//   -> analyse -> output.
#pragma once
#include <mpi.h>

#include <string>
#include <vector>

#include "app/scene.hpp"
#include "kernels/particles.hpp"

namespace granular {

struct RunOptions {
  std::string scene_file;          // empty: the embedded default
  std::vector<std::string> sets;   // --set overrides
  std::string out_dir;             // --out (overrides output.dir)
  std::string restart;             // --restart CHECKPOINT.h5 (or a folder: its newest checkpoint)
  bool allow_physics_change = false;
  bool overwrite = false;          // --overwrite: a fresh run may replace the results in its folder
  bool quiet = false;              // no progress lines (tests)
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
