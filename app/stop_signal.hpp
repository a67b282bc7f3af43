// The stop signal (internal to app/): the flag SIGTERM and SIGUSR1 set (install_stop_handlers), read by the step
// loop every step, and the check of it before the run's first step. Defined in simulation.cpp.
#pragma once
#include <mpi.h>

#include <csignal>

namespace granular::detail {

extern volatile std::sig_atomic_t g_signal;

// Collective: whether a stop signal reached any rank before the first step (then the run just ends, exit 0).
bool stopped_before_start(MPI_Comm comm, const char* during);

}  // namespace granular::detail
