// How the OpenMP team shares the kernels' loops that split positions by thread (the rebuild's scan, cell sort, gap
// pass and wake partition; the engine's segments). Equal shares unless the engine, having measured its threads'
// speeds (balance.by = "time": a core that runs slower gets less), sets others. Which thread does which positions
// never changes a bit of any result: each kernel's output is the same for any split.
#pragma once
#include <cstddef>
#include <vector>

namespace granular {

// Sets the shares for a team of cum.size() - 1 threads: thread t takes the fraction [cum[t], cum[t + 1]) of a loop
// (cum increasing from 0 to 1). Empty, or a team of another size: equal shares. Call outside parallel regions.
void set_team_shares(std::vector<double> cum);
const std::vector<double>& team_shares();

// The first position of part t of [0, n) cut by the shares cum (as above; empty, or of another size than nt + 1:
// equal parts): share_cut(n, 0, nt, cum) = 0, share_cut(n, nt, nt, cum) = n, non-decreasing in t.
inline std::size_t share_cut(std::size_t n, int t, int nt, const std::vector<double>& cum) {
  if (t <= 0) return 0;
  if (t >= nt) return n;
  if (cum.size() != static_cast<std::size_t>(nt) + 1)
    return n * static_cast<std::size_t>(t) / static_cast<std::size_t>(nt);
  const std::size_t q = static_cast<std::size_t>(static_cast<double>(n) * cum[static_cast<std::size_t>(t)]);
  return q < n ? q : n;
}

// The first position of thread t's share of [0, n) in a team of nt, by the team's shares.
inline std::size_t team_cut(std::size_t n, int t, int nt) { return share_cut(n, t, nt, team_shares()); }

}  // namespace granular
