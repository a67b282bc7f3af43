// How a kernel's parallel loop that splits positions by thread cuts them: thread t of nt takes the t-th of nt
// equal parts. Which thread does which positions never changes a bit of any result: each kernel's output is the
// same for any split.
#pragma once
#include <cstddef>

namespace granular {

// The first position of thread t's part of [0, n) in a team of nt: team_cut(n, 0, nt) = 0, team_cut(n, nt, nt) =
// n, non-decreasing in t.
inline std::size_t team_cut(std::size_t n, int t, int nt) {
  if (t <= 0) return 0;
  if (t >= nt) return n;
  return n * static_cast<std::size_t>(t) / static_cast<std::size_t>(nt);
}

}  // namespace granular
