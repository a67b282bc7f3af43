// How the OpenMP team shares the kernels' loops that split positions by thread (the rebuild's scan, cell sort, gap
// pass and wake partition; the engine's segments). Equal shares unless the engine, having measured its threads'
// speeds (balance.by = "time": a core that runs slower gets less), sets others. Which thread does which positions
// never changes a bit of any result: each kernel's output is the same for any split.
#pragma once
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <memory>
#include <thread>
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

// How many times a thread that waits for another's flag polls it before it starts yielding its core between polls,
// as libgomp's own waits do: with OMP_WAIT_POLICY=PASSIVE (scripts/mpirun sets it when ranks x threads exceed the
// cores, where the thread waited for may need this core to run) a thousand, else 2^18 (libgomp spins 300000
// times before it sleeps). A sched_yield is a system call, so yielding early in a dedicated team turns the wait into
// kernel time without shortening it. Read once.
inline int spins_before_yield() {
  static const int n = [] {
    const char* e = std::getenv("OMP_WAIT_POLICY");
    return e && (e[0] == 'P' || e[0] == 'p') ? 1000 : 1 << 18;
  }();
  return n;
}

// Waits until flag holds at least `value` (acquire): polls, then yields between polls (spins_before_yield).
inline void await_at_least(const std::atomic<std::int64_t>& flag, std::int64_t value) {
  const int spins = spins_before_yield();
  for (int spin = 0; flag.load(std::memory_order_acquire) < value; ++spin)
    if (spin > spins) std::this_thread::yield();
}

// A barrier of flags for a team inside one parallel region: each thread stores the barrier's number (its epoch) in
// a cache line of its own and waits until every other thread's line holds at least that. One line moves per
// other thread, where libgomp's barrier moved several (bench/RESULTS.md, BM_TeamSync). A release store and acquire
// loads: what a thread wrote
// before the barrier is visible to all after it, and no thread writes after it before every thread has read what
// it read before it. The epochs only grow (never reset), so the flags need no clearing between barriers and
// regions: every thread counts the same barriers and starts from epoch() read before the region.
// Waits poll, then yield (await_at_least).
class FlagBarrier {
 public:
  void resize(int threads) {
    flags_.reset(new Line[static_cast<std::size_t>(threads)]);
    epoch_ = 0;
  }
  std::int64_t epoch() const { return epoch_; }
  void set_epoch(std::int64_t e) { epoch_ = e; }  // after the region, the epoch its threads reached
  // thread t of nt: the barrier numbered ep (one more than this thread's last)
  void wait(int t, int nt, std::int64_t ep) const {
    flags_[static_cast<std::size_t>(t)].v.store(ep, std::memory_order_release);
    for (int u = 0; u < nt; ++u)
      if (u != t) await_at_least(flags_[static_cast<std::size_t>(u)].v, ep);
  }

 private:
  struct alignas(64) Line {
    std::atomic<std::int64_t> v{0};
  };
  std::unique_ptr<Line[]> flags_;
  std::int64_t epoch_ = 0;
};

}  // namespace granular
