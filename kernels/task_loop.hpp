// The one way a kernel spreads a loop over the threads: task_loop(parts, body) runs body(c) for the parts c in
// [0, parts) as OpenMP tasks, and part_cut says where part c of an index range begins. Every part's output is its
// own (a range of the result, or a partial sum merged exactly afterwards), so which thread runs which part, in which
// order, and how many parts there are change no bit of any result.
//
// Parts, not threads: a team with one slow core (a neighbour's process, a busy hyperthread) takes fewer parts
// there, and the rest move to the others; a fixed split by thread would wait for the slow one.
#pragma once
#include <algorithm>
#include <cstddef>
#include <omp.h>

namespace granular {

// The first index of part c of [0, n) in nc equal parts: part_cut(n, 0, nc) = 0, part_cut(n, nc, nc) = n,
// non-decreasing in c.
inline std::size_t part_cut(std::size_t n, int c, int nc) {
  if (c <= 0) return 0;
  if (c >= nc) return n;
  return n * static_cast<std::size_t>(c) / static_cast<std::size_t>(nc);
}

// The team a task loop would run on: the enclosing one inside a parallel region, else the one a region would get.
inline int loop_threads() { return omp_in_parallel() ? omp_get_num_threads() : omp_get_max_threads(); }

// How many parts a loop over n items is cut into: one on one thread (no task at all), else about 8 per thread, so
// that the team can even out uneven parts and uneven cores, but none under 64 items (a task costs microseconds).
inline int loop_parts(std::size_t n) {
  const int t = loop_threads();
  if (t <= 1 || n == 0) return 1;
  const std::size_t by_size = (n + 63) / 64;
  return static_cast<int>(std::min<std::size_t>(by_size, static_cast<std::size_t>(8 * t)));
}

// body(c) for c in [0, parts), each a task, returning once all are done. Inside a parallel region it must be called
// by one thread (the team's master in a region where the others wait for tasks, or a task): a taskloop, whose end
// waits for its tasks only. Outside, it opens a region of its own with one thread creating the tasks. On one thread,
// or with one part, a plain loop.
namespace detail {
// (a function of its own, not a lambda: Clang 14 crashes generating a taskloop inside a lambda)
template <class Fn>
void taskloop_parts(int parts, Fn& body) {
#pragma omp taskloop grainsize(1) default(shared)
  for (int c = 0; c < parts; ++c) body(c);
}
}  // namespace detail

template <class Fn>
void task_loop(int parts, Fn&& body) {
  if (parts <= 1 || loop_threads() <= 1) {
    for (int c = 0; c < parts; ++c) body(c);
    return;
  }
  if (omp_in_parallel()) {
    detail::taskloop_parts(parts, body);
    return;
  }
#pragma omp parallel
#pragma omp single
  detail::taskloop_parts(parts, body);
}

// body(lo, hi) for each of the loop_parts(n) parts [lo, hi) of [0, n), a task each (task_loop).
template <class Fn>
void task_ranges(std::size_t n, Fn&& body) {
  const int parts = loop_parts(n);
  task_loop(parts, [&](int c) { body(part_cut(n, c, parts), part_cut(n, c + 1, parts)); });
}

}  // namespace granular
