// `granular converge`: error against run time over a ladder of time steps.
#pragma once
#include <mpi.h>

#include <string>
#include <vector>

namespace granular {

struct ConvergeOptions {
  std::string scene_file;
  std::vector<std::string> sets;
  std::string out_dir;
  int levels = 5;         // dt_coarse / 2^k for k < levels: the finest is 2^(levels-1) = 16 times finer at 5
  double t_window = 0;    // simulated time of each run (0: 20 collision times, at least 0.2)
};

int run_converge(MPI_Comm comm, const ConvergeOptions& opt);

}  // namespace granular
