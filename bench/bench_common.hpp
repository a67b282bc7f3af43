// What the benchmark files of granular_bench share: the wall clock their timers read and the registration
// functions bench_kernels.cpp's register_all calls.
#pragma once
#include <chrono>

namespace granular::bench {

using Clock = std::chrono::steady_clock;
inline double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// bench_tasks.cpp: OpenMP tasks over blocks of particles. small: the --granular_size=small sizes.
void register_task_benchmarks(bool small);

}  // namespace granular::bench
