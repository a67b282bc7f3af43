// What OpenMP tasks over blocks of particles cost, for a task-based step: the per-step kick-drift
// (kick_drift<3, true>, the engine's first half of the step with the pending kick) over N particles cut into
// blocks, run as a static parallel loop and as tasks created in three ways. Every variant does the same
// per-block work (the kernel, the record of the thread that ran the block, its DriftStats) and the same
// reduction of the blocks' DriftStats after each step, so the differences are the cost of the scheduling.
//
// The particle arrays are plain (uniform positions, the scene's velocities, a small acceleration): the
// kernel's cost does not depend on the values, and no neighbour lists are needed.
#include <benchmark/benchmark.h>
#include <omp.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "app/scene.hpp"
#include "bench/bench_common.hpp"
#include "kernels/integrate.hpp"
#include "kernels/rng.hpp"

namespace granular::bench {
namespace {

// What one block's task leaves: a cache line of its own, so that the blocks' records written by different
// threads do not share lines.
struct alignas(64) BlockRecord {
  DriftStats ds;
  int last_thread = -1;       // the thread that ran this block the step before (-1: none yet)
  std::int64_t same = 0;      // steps run on that same thread
  std::int64_t compared = 0;  // steps that had a step before
};

struct BlockedParticles {
  std::size_t n, block, nb;
  double dt, L;
  std::array<std::vector<double>, 3> xs, vs, as;
  double* x[3];
  double* v[3];
  const double* a[3];
  std::vector<BlockRecord> rec;
  DriftStats step{};  // the reduction of the last step

  BlockedParticles(std::size_t n_, std::size_t block_)
      : n(n_), block(block_), nb((n_ + block_ - 1) / block_) {
    const Scene sc = load_scene("", {"system.particles=" + std::to_string(n)});
    dt = sc.dt;
    L = sc.L;
    const double sd = std::sqrt(sc.sigma);
    for (int k = 0; k < 3; ++k) {
      xs[k].resize(n);
      vs[k].resize(n);
      as[k].resize(n);
    }
    for (std::size_t i = 0; i < n; ++i) {
      CounterRng pos(sc.seed, i, 3), vel(sc.seed, i, 2), acc(sc.seed, i, 7);
      for (int k = 0; k < 3; ++k) {
        xs[k][i] = pos.uniform(static_cast<std::uint64_t>(k)) * L;
        vs[k][i] = sd * vel.normal(static_cast<std::uint64_t>(k));
        as[k][i] = 1e-3 * sd * acc.normal(static_cast<std::uint64_t>(k));
      }
    }
    for (int k = 0; k < 3; ++k) {
      x[k] = xs[k].data();
      v[k] = vs[k].data();
      a[k] = as[k].data();
    }
    rec.resize(nb);
  }

  void run_block(std::size_t c) {
    const std::size_t b = c * block, e = std::min(n, b + block);
    BlockRecord& r = rec[c];
    const int t = omp_get_thread_num();
    if (r.last_thread >= 0) {
      ++r.compared;
      r.same += r.last_thread == t ? 1 : 0;
    }
    r.last_thread = t;
    r.ds = kick_drift<3, true>(x, v, a, b, e, dt, L);
  }

  void reduce() {
    DriftStats out;
    for (const BlockRecord& r : rec) {
      out.step2 = std::max(out.step2, r.ds.step2);
      out.finite = out.finite && r.ds.finite;
    }
    step = out;
  }

  void reset_counts() {
    for (BlockRecord& r : rec) r.same = r.compared = 0;
  }
  double same_thread_fraction() const {
    std::int64_t same = 0, compared = 0;
    for (const BlockRecord& r : rec) {
      same += r.same;
      compared += r.compared;
    }
    return compared > 0 ? static_cast<double>(same) / static_cast<double>(compared) : 0.0;
  }
};

enum Schedule : int { kParallelFor = 0, kSingleTasks = 1, kOwnerTasks = 2, kPersistentTaskwait = 3 };

// `steps` steps of kick_drift over the blocks, scheduled as `how` says.
void run_steps(BlockedParticles& s, int how, int steps) {
  const std::size_t nb = s.nb;
  switch (how) {
    case kParallelFor:  // one static loop over the blocks per step
      for (int k = 0; k < steps; ++k) {
#pragma omp parallel for schedule(static)
        for (std::size_t c = 0; c < nb; ++c) s.run_block(c);
        s.reduce();
      }
      break;
    case kSingleTasks:  // a region per step; one thread creates every block's task
      for (int k = 0; k < steps; ++k) {
#pragma omp parallel
#pragma omp single
        for (std::size_t c = 0; c < nb; ++c) {
#pragma omp task firstprivate(c)
          s.run_block(c);
        }
        s.reduce();
      }
      break;
    case kOwnerTasks:  // a region per step; each thread creates the tasks of its static share of blocks
      for (int k = 0; k < steps; ++k) {
#pragma omp parallel
        {
          const auto t = static_cast<std::size_t>(omp_get_thread_num());
          const auto nt = static_cast<std::size_t>(omp_get_num_threads());
          for (std::size_t c = nb * t / nt; c < nb * (t + 1) / nt; ++c) {
#pragma omp task firstprivate(c)
            s.run_block(c);
          }
        }  // the region's closing barrier completes the tasks
        s.reduce();
      }
      break;
    case kPersistentTaskwait:  // one region for all steps; one thread creates each step's tasks, then waits
#pragma omp parallel
#pragma omp single
      for (int k = 0; k < steps; ++k) {
        for (std::size_t c = 0; c < nb; ++c) {
#pragma omp task firstprivate(c)
          s.run_block(c);
        }
#pragma omp taskwait
        s.reduce();
      }
      break;
    default:
      break;
  }
}

int g_steps_per_iteration = 20;

// Seconds per step of the static loop (kParallelFor) per (N, block), the last run of this process: the base
// of the task overhead counter of the task variants registered after it (absent when a filter skips it).
std::map<std::pair<std::int64_t, std::int64_t>, double> g_static_step_seconds;

// Times `steps_per_iteration` steps per iteration. Counters: us_per_step; blocks (tasks per step);
// same_thread_fraction, the share of the blocks' steps that ran on the thread that ran that block the step
// before; for the task schedules, us_per_task_overhead = (their time per step - the static loop's) / blocks.
double time_steps(benchmark::State& st, BlockedParticles& s, int how) {
  run_steps(s, how, 1);  // warm: the arrays in cache, the team started
  s.reset_counts();
  double total = 0;
  for (auto _ : st) {
    const auto t0 = Clock::now();
    run_steps(s, how, g_steps_per_iteration);
    total += seconds_since(t0);
    benchmark::DoNotOptimize(s.step);
  }
  const double per_step = total / (static_cast<double>(st.iterations()) * g_steps_per_iteration);
  st.counters["us_per_step"] = per_step * 1e6;
  st.counters["same_thread_fraction"] = s.same_thread_fraction();
  st.counters["threads"] = omp_get_max_threads();
  if (!s.step.finite) st.SkipWithError("kick_drift went non-finite");
  return per_step;
}

// The four schedules of one step's kick-drift over blocks (arg N, block): (a) parallel_for, a static loop
// per step; (b) single_tasks, a region per step whose single thread creates one task per block; (c)
// owner_tasks, a region per step in which each thread creates the tasks of its own static share of blocks;
// (d) persistent_taskwait, one region for the iteration's steps, its single thread creating each step's tasks
// and waiting for them (taskwait). us_per_task_overhead compares (b) to (d) with (a) on the same N and block.
void BM_TaskPerBlock(benchmark::State& st, int how) {
  BlockedParticles s(static_cast<std::size_t>(st.range(0)), static_cast<std::size_t>(st.range(1)));
  const double per_step = time_steps(st, s, how);
  const auto key = std::make_pair(st.range(0), st.range(1));
  st.counters["blocks"] = static_cast<double>(s.nb);
  if (how == kParallelFor) {
    g_static_step_seconds[key] = per_step;
  } else if (auto it = g_static_step_seconds.find(key); it != g_static_step_seconds.end()) {
    st.counters["us_per_task_overhead"] = (per_step - it->second) * 1e6 / static_cast<double>(s.nb);
  }
}

// Block size sweep of schedule (d), one persistent region with a taskwait per step (arg N, block:
// particles per block): time per step and tasks per step.
void BM_BlockSize(benchmark::State& st) {
  BlockedParticles s(static_cast<std::size_t>(st.range(0)), static_cast<std::size_t>(st.range(1)));
  time_steps(st, s, kPersistentTaskwait);
  st.counters["tasks_per_step"] = static_cast<double>(s.nb);
}

// What a block's changing cores costs (arg N, block; variant kept or moved). One region for all steps; each step,
// thread t runs the blocks c with (c + shift) mod T = t, then a barrier. kept: shift 0, every block on the same
// thread each step. moved: shift = the step, so with two or more threads every block runs on another thread than
// the step before (its lines come from another core's cache). The same work and the same synchronization: the
// difference is the cost of the move. moved reports ns_per_particle_moved = (its time per step - kept's) / N
// (every particle's block moved once per step) and us_per_block_moved.
std::map<std::pair<std::int64_t, std::int64_t>, double> g_kept_step_seconds;

void BM_BlockMoves(benchmark::State& st, bool move) {
  BlockedParticles s(static_cast<std::size_t>(st.range(0)), static_cast<std::size_t>(st.range(1)));
  const std::size_t T = static_cast<std::size_t>(omp_get_max_threads());
  std::int64_t k0 = 0;
  auto steps = [&](int count) {
#pragma omp parallel
    {
      const std::size_t t = static_cast<std::size_t>(omp_get_thread_num());
      for (int k = 0; k < count; ++k) {
        const std::size_t shift = move ? static_cast<std::size_t>(k0 + k) : 0;
        for (std::size_t c = 0; c < s.nb; ++c)
          if ((c + shift) % T == t) s.run_block(c);
#pragma omp barrier
#pragma omp single
        s.reduce();
      }
    }
    k0 += count;
  };
  steps(2);  // warm
  s.reset_counts();
  double total = 0;
  for (auto _ : st) {
    const auto t0 = Clock::now();
    steps(g_steps_per_iteration);
    total += seconds_since(t0);
    benchmark::DoNotOptimize(s.step);
  }
  const double per_step = total / (static_cast<double>(st.iterations()) * g_steps_per_iteration);
  const auto key = std::make_pair(st.range(0), st.range(1));
  st.counters["us_per_step"] = per_step * 1e6;
  st.counters["same_thread_fraction"] = s.same_thread_fraction();
  st.counters["threads"] = static_cast<double>(T);
  st.counters["block_KiB"] = static_cast<double>(s.block) * 9.0 * 8.0 / 1024.0;  // x, v, a
  if (!move) {
    g_kept_step_seconds[key] = per_step;
  } else if (auto it = g_kept_step_seconds.find(key); it != g_kept_step_seconds.end()) {
    st.counters["ns_per_particle_moved"] = (per_step - it->second) * 1e9 / static_cast<double>(s.n);
    st.counters["us_per_block_moved"] = (per_step - it->second) * 1e6 / static_cast<double>(s.nb);
  }
  if (!s.step.finite) st.SkipWithError("kick_drift went non-finite");
}

}  // namespace

void register_task_benchmarks(bool small) {
  const std::int64_t n = small ? 4096 : 131072;
  const std::int64_t block = small ? 256 : 1024;
  g_steps_per_iteration = small ? 10 : 20;
  const auto rt = [](benchmark::internal::Benchmark* b) {
    return b->UseRealTime()->Unit(benchmark::kMicrosecond);
  };
  // parallel_for first: the task variants' overhead counter needs its time.
  for (const auto& [name, how] : {std::pair{"BM_TaskPerBlock/parallel_for", int{kParallelFor}},
                                  std::pair{"BM_TaskPerBlock/single_tasks", int{kSingleTasks}},
                                  std::pair{"BM_TaskPerBlock/owner_tasks", int{kOwnerTasks}},
                                  std::pair{"BM_TaskPerBlock/persistent_taskwait", int{kPersistentTaskwait}}})
    rt(benchmark::RegisterBenchmark(name, BM_TaskPerBlock, how))->Args({n, block})->ArgNames({"N", "block"});
  auto* bs = rt(benchmark::RegisterBenchmark("BM_BlockSize", BM_BlockSize))->ArgNames({"N", "block"});
  const std::vector<std::int64_t> sizes =
      small ? std::vector<std::int64_t>{256, 1024} : std::vector<std::int64_t>{256, 1024, 4096, 16384, 65536};
  for (const std::int64_t b : sizes) bs->Args({n, b});
  // kept before moved at each (N, block): moved's counters need kept's time
  // (N, block): a working set that fits the cores' private caches (8192 particles, 576 KiB of x, v, a), and one
  // that does not (131072, 9 MiB)
  using NB = std::pair<std::int64_t, std::int64_t>;
  const std::vector<NB> move_cases =
      small ? std::vector<NB>{{4096, 256}}
            : std::vector<NB>{{8192, 1024}, {8192, 4096}, {131072, 1024}, {131072, 8192}, {131072, 65536}};
  for (const auto& [mn, b] : move_cases)
    for (const auto& [name, move] : {std::pair{"BM_BlockMoves/kept", false}, std::pair{"BM_BlockMoves/moved", true}})
      rt(benchmark::RegisterBenchmark(name, BM_BlockMoves, move))->Args({mn, b})->ArgNames({"N", "block"});
}

}  // namespace granular::bench
