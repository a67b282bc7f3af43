#include "comm/placement.hpp"

#include <omp.h>
#include <sched.h>

#include <vector>

#include <fmt/core.h>

#include "comm/collective.hpp"

namespace granular::comm {

namespace {
// The CPUs this rank's team may use. With OpenMP binding on, the places of the calling thread's partition: once a
// parallel region has run, the runtime has bound the master thread to its own place, so the thread's affinity mask
// names one core however many the rank was given. Without binding, the thread's mask (the rank's).
int team_cpus(int threads) {
  if (omp_get_proc_bind() != omp_proc_bind_false && omp_get_num_places() > 0) {
    std::vector<int> places(static_cast<std::size_t>(omp_get_partition_num_places()));
    omp_get_partition_place_nums(places.data());
    int n = 0;
    for (const int p : places) n += omp_get_place_num_procs(p);
    if (n > 0) return n;
  }
  cpu_set_t set;
  CPU_ZERO(&set);
  return sched_getaffinity(0, sizeof set, &set) == 0 ? CPU_COUNT(&set) : threads;  // unknown: assume it fits
}
}  // namespace

Placement check_placement(MPI_Comm comm, int threads) {
  int rank = 0;
  MPI_Comm_rank(comm, &rank);
  int cpus = team_cpus(threads);
  if (cpus < 1) cpus = 1;
  const int shorts = cpus < threads ? 1 : 0;
  int loc[4] = {threads, -cpus, shorts, shorts ? -rank : -2147483647}, glob[4] = {0, 0, 0, 0};
  check_mpi(MPI_Allreduce(loc, glob, 2, MPI_INT, MPI_MAX, comm), "check_placement");
  check_mpi(MPI_Allreduce(loc + 2, glob + 2, 1, MPI_INT, MPI_SUM, comm), "check_placement");
  check_mpi(MPI_Allreduce(loc + 3, glob + 3, 1, MPI_INT, MPI_MAX, comm), "check_placement");
  Placement p;
  p.threads = glob[0];
  p.min_cpus = -glob[1];
  p.ranks_short = glob[2];
  p.first_short = glob[2] > 0 ? -glob[3] : -1;
  return p;
}

std::string placement_warning(const Placement& p) {
  if (p.ranks_short == 0) return {};
  return fmt::format(
      "warning: {} OpenMP threads per rank, but {} rank(s) (the first: rank {}) may run on only {} CPU(s): threads "
      "share cores and the run slows by up to {}x; start with scripts/mpirun, or give each rank its cores: mpirun "
      "--map-by slot:PE={} --bind-to core",
      p.threads, p.ranks_short, p.first_short, p.min_cpus, p.threads / p.min_cpus, p.threads);
}

}  // namespace granular::comm
