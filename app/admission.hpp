// Memory admission: a run whose estimated peak does not fit the memory a rank can have is refused before
// anything large is allocated (exit 2 with the estimate, the limit and the largest N that fits), instead of
// ending in the OOM killer (no message) or std::bad_alloc part-way through the setup.
#pragma once
#include <mpi.h>

#include "app/scene.hpp"

namespace granular {

// The peak memory of a run of sc on `ranks` ranks: the particle arrays with their ghost layers, and the rebuild's
// peak or the standing lists, whichever is larger, with the lists of a uniform gas at the scene's density and full
// skin; what `granular info` reports. It leaves out the libraries' fixed cost per process, and a gas that clusters
// holds longer lists than a uniform one (the adaptive skin shortens them again as it cools): a run right at the
// limit can still fail to allocate, and then ends with the out-of-memory message (exit 2).
struct MemoryEstimate {
  double bytes_per_particle = 0;  // ghosts included
  double total_bytes = 0;         // over all ranks
};
MemoryEstimate memory_estimate(const Scene& sc, int ranks);

// Collective. Throws InputError on every rank if some rank's share of the estimate exceeds what that rank can
// have: MemAvailable (/proc/meminfo), or the cgroup v2 limit less its usage where that is smaller, divided
// among the ranks on the node. Where neither can be read, it admits.
void admit_memory(MPI_Comm comm, const Scene& sc);

}  // namespace granular
