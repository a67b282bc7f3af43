// General particle redistribution (MPI_Alltoallv): used at start-up, on restart, at neighbour rebuilds (migration)
// and when slab boundaries move. Neighbour-only exchange would be cheaper at thousands of ranks; the counts
// exchange here is one MPI_Alltoall of P ints per rebuild (see docs/SCALING.md).
#pragma once
#include <mpi.h>

#include <vector>

#include "kernels/particles.hpp"

namespace granular::comm {

// Sends owned particle i (i < p.nlocal) to rank dest[i]; afterwards p holds exactly the particles sent to this rank
// (nlocal updated, nghost = 0), in order of source rank, then source order. Carries id, x, v, a.
void redistribute(MPI_Comm comm, Particles& p, const std::vector<int>& dest);

}  // namespace granular::comm
