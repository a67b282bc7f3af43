// Driver for the checkpoint module, outside GoogleTest:
//   write_test_checkpoint --out DIR [--particles N] [--dim D] [--step S]
//       writes a deterministic checkpoint (particles scattered over the ranks in a shuffled, uneven way) and
//       prints its path; the h5py layout test and scripts/to_lammps_data.py read it.
//   write_test_checkpoint --out DIR --particles N --bench R
//       times R write/read cycles and prints the first and the best of the others (MB/s of particle data).
//   write_test_checkpoint --out DIR --from CHECKPOINT --poison FIELD:ID:K:VALUE
//       rewrites a valid checkpoint with one value changed (FIELD position, velocity or acceleration of particle
//       ID, component K; VALUE as strtod reads it: nan, inf, 1e9), under a valid checksum: the fault tests'
//       crafted files.
//   --chunk-rows C (either mode) makes the writer redistribute in rounds of C rows (0: its own rule).
// The particle values are a function of the id alone, so the test can recompute them (see particle_value
// below: the same formula appears in tests/test_checkpoint_layout.py).
#include <mpi.h>

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "io/checkpoint.hpp"

using namespace granular;

namespace {

// Exactly representable values, so Python can recompute them bit for bit: field f (0 x, 1 v, 2 a), component
// k.
double particle_value(std::uint64_t id, int f, int k, double box) {
  const double frac = static_cast<double>((id * 7919 + 104729 * k + 31 * f) % 65536) / 65536.0;
  return f == 0 ? frac * box : (frac - 0.5) * (f == 1 ? 2.0 : 0.25);
}

}  // namespace

int main(int argc, char** argv) {
  int provided = 0;
  MPI_Init_thread(&argc, &argv, MPI_THREAD_SERIALIZED, &provided);
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  std::string out, from, poison;
  long long n = 1000, step = 42;
  int dim = 3, bench = 0;
  CheckpointWriteOptions opt;
  for (int i = 1; i + 1 < argc; i += 2) {
    std::string k = argv[i];
    if (k == "--out")
      out = argv[i + 1];
    else if (k == "--particles")
      n = std::atoll(argv[i + 1]);
    else if (k == "--dim")
      dim = std::atoi(argv[i + 1]);
    else if (k == "--step")
      step = std::atoll(argv[i + 1]);
    else if (k == "--bench")
      bench = std::atoi(argv[i + 1]);
    else if (k == "--from")
      from = argv[i + 1];
    else if (k == "--poison")
      poison = argv[i + 1];
    else if (k == "--chunk-rows")
      opt.chunk_rows = static_cast<std::size_t>(std::atoll(argv[i + 1]));
    else {
      if (rank == 0) std::fprintf(stderr, "error: unknown option %s\n", k.c_str());
      MPI_Finalize();
      return 2;
    }
  }
  if (out.empty()) {
    if (rank == 0)
      std::fprintf(stderr, "usage: write_test_checkpoint --out DIR [--particles N] [--dim D] [--bench R]\n");
    MPI_Finalize();
    return 2;
  }
  if (!from.empty()) {
    char field[32] = {0};
    unsigned long long pid = 0;
    int comp = 0;
    char value[64] = {0};
    if (std::sscanf(poison.c_str(), "%31[a-z]:%llu:%d:%63s", field, &pid, &comp, value) != 4) {
      if (rank == 0) std::fprintf(stderr, "error: --poison wants FIELD:ID:K:VALUE\n");
      MPI_Finalize();
      return 2;
    }
    int rc = 0;
    try {
      Particles q;
      CheckpointMeta meta = read_checkpoint(MPI_COMM_WORLD, from, q);
      const std::string f = field;
      auto& arr = f == "position" ? q.x : f == "velocity" ? q.v : q.a;
      for (std::size_t j = 0; j < q.nlocal; ++j)
        if (q.id[j] == pid) arr[static_cast<std::size_t>(comp)][j] = std::strtod(value, nullptr);
      const std::string path = write_checkpoint(MPI_COMM_WORLD, out, q, meta, 0);
      if (rank == 0) std::printf("%s\n", path.c_str());
    } catch (const Error& e) {
      if (rank == 0) std::fprintf(stderr, "error: %s\n", e.what());
      rc = e.code;
    }
    MPI_Finalize();
    return rc;
  }
  const double box = 10.0 + dim;
  // Rank r holds the ids with (id * 2654435761) % (P + 1) % P == r (rank 0 gets about twice its share), in
  // descending order, so the writer really has to redistribute and sort.
  Particles p;
  p.dim = dim;
  std::vector<std::uint64_t> mine;
  for (long long i = n - 1; i >= 0; --i)
    if (static_cast<int>((static_cast<std::uint64_t>(i) * 2654435761ULL) % (size + 1) % size) == rank)
      mine.push_back(static_cast<std::uint64_t>(i));
  p.reserve_total(mine.size());
  for (std::size_t j = 0; j < mine.size(); ++j) {
    p.id[j] = mine[j];
    for (int k = 0; k < dim; ++k) {
      p.x[k][j] = particle_value(mine[j], 0, k, box);
      p.v[k][j] = particle_value(mine[j], 1, k, box);
      p.a[k][j] = particle_value(mine[j], 2, k, box);
    }
  }
  p.nlocal = mine.size();
  CheckpointMeta meta;
  meta.step = step;
  meta.time = 0.125 * static_cast<double>(step);
  meta.dim = dim;
  meta.box = box;
  meta.particles = n;
  meta.scene_toml = "[system]\ndimension = " + std::to_string(dim) + "\nparticles = " + std::to_string(n) +
                    "\n[initial]\nseed = 12345\n";
  meta.seed = 12345;
  meta.rebuilds = 7;

  int rc = 0;
  try {
    if (bench <= 0) {
      std::string path = write_checkpoint(MPI_COMM_WORLD, out, p, meta, 0, opt);
      if (rank == 0) std::printf("%s\n", path.c_str());
    } else {
      const double mb = static_cast<double>(n) * (8.0 + 3.0 * 8.0 * dim) / 1e6;
      // The first cycle pays the first touch of every buffer (the fresh restart's case); the best of the rest
      // is the steady state of periodic checkpoints, whose buffers are reused.
      double first_w = 0, first_r = 0, best_w = 1e300, best_r = 1e300;
      Particles q;
      // Each cycle writes a new file, as a run's checkpoints are, next to none of its predecessors (the previous
      // one is removed outside the timing, as dd's target is a new file): the write, not the retention's unlink.
      std::string prev;
      for (int r = 0; r < bench; ++r) {
        if (rank == 0 && !prev.empty()) std::filesystem::remove(prev);
        meta.step = step + r;
        MPI_Barrier(MPI_COMM_WORLD);
        double t0 = MPI_Wtime();
        std::string path = write_checkpoint(MPI_COMM_WORLD, out, p, meta, 0, opt);
        prev = path;
        double t1 = MPI_Wtime();
        read_checkpoint(MPI_COMM_WORLD, path, q);
        double t2 = MPI_Wtime();
        double w = t1 - t0, rd = t2 - t1, wmax = 0, rmax = 0;
        MPI_Allreduce(&w, &wmax, 1, MPI_DOUBLE, MPI_MAX, MPI_COMM_WORLD);
        MPI_Allreduce(&rd, &rmax, 1, MPI_DOUBLE, MPI_MAX, MPI_COMM_WORLD);
        if (r == 0) {
          first_w = wmax;
          first_r = rmax;
        } else {
          best_w = std::min(best_w, wmax);
          best_r = std::min(best_r, rmax);
        }
        if (rank == 0 && r + 1 == bench) std::filesystem::remove(path);
      }
      if (bench == 1) {
        best_w = first_w;
        best_r = first_r;
      }
      if (rank == 0)
        std::printf(
            "ranks=%d particles=%lld data_MB=%.1f first_write_MBps=%.0f write_s=%.3f write_MBps=%.0f "
            "first_read_MBps=%.0f read_s=%.3f read_MBps=%.0f\n",
            size, n, mb, mb / first_w, best_w, mb / best_w, mb / first_r, best_r, mb / best_r);
    }
  } catch (const Error& e) {
    if (rank == 0) std::fprintf(stderr, "error: %s\n", e.what());
    rc = e.code;
  }
  MPI_Finalize();
  return rc;
}
