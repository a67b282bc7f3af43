#include "app/admission.hpp"

#include <fmt/core.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <memory>
#include <sstream>
#include <string>

#include "comm/collective.hpp"
#include "comm/runtime.hpp"
#include "kernels/errors.hpp"

namespace granular {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kInf = std::numeric_limits<double>::infinity();

double read_number(const std::string& path) {
  std::ifstream in(path);
  std::string s;
  if (!(in >> s) || s == "max") return kInf;
  char* end = nullptr;
  const double v = std::strtod(s.c_str(), &end);
  return end && *end == '\0' ? v : kInf;
}

double mem_available_bytes() {
  std::ifstream in("/proc/meminfo");
  std::string key, unit;
  double kb = 0;
  while (in >> key >> kb) {
    std::getline(in, unit);
    if (key == "MemAvailable:") return kb * 1024.0;
  }
  return kInf;
}

// The cgroup v2 limit left to this process's group: memory.max - memory.current of its own group, or of the
// namespace's root view.
double cgroup_left_bytes() {
  std::ifstream in("/proc/self/cgroup");
  std::string line, rel;
  while (std::getline(in, line))
    if (line.rfind("0::", 0) == 0) rel = line.substr(3);
  double best = kInf;
  for (const std::string& dir : {std::string("/sys/fs/cgroup") + rel, std::string("/sys/fs/cgroup")}) {
    const double max = read_number(dir + "/memory.max");
    if (std::isfinite(max)) best = std::min(best, max - std::min(max, read_number(dir + "/memory.current")));
  }
  return best;
}

std::string gib(double b) { return fmt::format("{:.3g} GiB", b / 1073741824.0); }

}  // namespace

MemoryEstimate memory_estimate(const Scene& sc, int ranks) {
  const double cutoff = 2.0 * sc.R + sc.skin;
  const int layers = static_cast<int>(std::floor(sc.L / cutoff));
  const double n = static_cast<double>(sc.particles) / std::pow(sc.L, sc.dim);
  const double shell = sc.dim == 3 ? 4.0 / 3.0 * kPi * std::pow(cutoff, 3) : kPi * cutoff * cutoff;
  const double entries = n * shell;  // list entries per particle of a uniform gas at the full skin
  // The arrays of id, x, v and a, sized with the ghosts and 1/32 headroom (Particles::reserve_total), then the larger
  // of the rebuild's peak (the wake partition: the lists twice, 4 + 4 E each, the order and its inverse 8, the keys
  // 2) and the standing lists between rebuilds (offsets 4, per entry index 4, gap 4 and flight 2, the free-flight
  // claims and marks 3), and 6 for the rest (analysis, blocks, the allocator).
  const double ghost_frac = std::min(1.0, 2.0 * ranks / std::max(1, layers));
  const double state = (8.0 + 3.0 * 8.0 * sc.dim) * (1.0 + 1.0 / 32.0) * (1.0 + ghost_frac);
  const double per = state + std::max(18.0 + 8.0 * entries, 7.0 + 10.0 * entries) + 6.0;
  MemoryEstimate e;
  e.bytes_per_particle = per;
  e.total_bytes = static_cast<double>(sc.particles) * e.bytes_per_particle;
  return e;
}

void admit_memory(MPI_Comm comm, const Scene& sc) {
  int size = 1;
  MPI_Comm_size(comm, &size);
  const int node_ranks = comm::ranks_on_node(comm);
  const double avail = mem_available_bytes(), cg = cgroup_left_bytes();
  const double limit = std::min(avail, cg) / node_ranks;
  const MemoryEstimate e = memory_estimate(sc, size);
  const double mine = e.total_bytes / size;
  std::unique_ptr<Error> err;
  if (std::isfinite(limit) && mine > limit) {
    const double fit = std::floor(limit * size / e.bytes_per_particle);
    err = std::make_unique<InputError>(
        fmt::format("system.particles = {} needs about {} per rank (estimate, {:.0f} B per particle) on {} "
                    "rank(s), more than "
                    "the {} a rank can have here ({} {} shared by {} rank(s) on this node); at most about "
                    "{:.4g} particles fit "
                    "on {} rank(s): use fewer particles or more nodes",
                    sc.particles, gib(mine), e.bytes_per_particle, size, gib(limit),
                    cg < avail ? "cgroup memory.max, left:" : "MemAvailable", gib(std::min(avail, cg)),
                    node_ranks, fit, size));
  }
  comm::agree(comm, err.get());
}

}  // namespace granular
