// Where a rank's OpenMP threads may run: the logical CPUs of each rank's affinity mask against its thread count.
// Open MPI binds each rank to one core by default, so OMP_NUM_THREADS = T under a plain mpirun puts all T threads
// of a rank on one core; the run then goes at 1/T of its speed without a word unless someone looks.
#pragma once
#include <mpi.h>

#include <string>

namespace granular::comm {

struct Placement {
  int threads = 1;          // OpenMP threads per rank (the largest over the ranks)
  int min_cpus = 1;         // the fewest logical CPUs in a rank's affinity mask
  int ranks_short = 0;      // ranks whose mask holds fewer CPUs than their threads
  int first_short = -1;     // the lowest such rank
};

// Collective.
Placement check_placement(MPI_Comm comm, int threads);

// One line for the user when some rank's threads share CPUs, with the fix; empty otherwise.
std::string placement_warning(const Placement& p);

}  // namespace granular::comm
