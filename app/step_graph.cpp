// A step's task graph (step_graph: the woken sleepers' drift, the ghost refresh, the force per block, the next
// kick-drift) and the kick-drift over the blocks outside it (integrate_first, integrate_second).
#include "app/engine.hpp"

#include <omp.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cstdint>
#include <type_traits>
#include <utility>
#include <vector>

namespace granular::detail {

// The step's task graph. One task per block for each of: the drift of its sleepers that woke at this step, and its
// force; (then_drift) one per boundary group for the next step's kick-drift, while an interior segment's kick-drift
// runs at the end of the last force task that reads it (readers_; with at least 4 segments a thread, else a task
// too); on several ranks the ghost refresh as three tasks (pack the left send range, pack the right, post) and one
// that completes it. Dependencies (tokens, see dep_):
//   wake drift(b), kick-drift(b)  inout  block b         writes b's x, v
//   force(b)                       in    each block b reads, and the ghosts if b is a boundary group
//   pack(side)                     in    every boundary group (the send ranges are theirs)
//   complete(halo)                 out   the ghosts
// so a force task starts once the blocks it reads have moved, interior forces run while the messages are in flight,
// and a block moves on (kick-drift) once every force that reads it is done: no barrier inside the step. MPI is
// called from whichever thread runs a halo task, never from two at once (the halo tasks are a chain, and the
// loop's own calls come after the graph): MPI_THREAD_SERIALIZED. The interior force tasks are created before the
// one that completes the refresh, so that a thread blocks in it only once they have been taken.
// Any order of running these tasks gives the same bits: each particle's force is the sum over its list in id order,
// and the statistics merge by max and integer sums. tasks.order_seed creates each phase's tasks in a shuffled order,
// for the tests that say so.
template <int D, unsigned F>
ForceStats Engine::step_graph(bool refresh, int woke_from, bool then_drift) {
  const bool halo = refresh && size_ > 1;  // one rank: its lists name no ghost (rebuild)
  const bool split = halo && slab_.refresh_gathers();
  const int nb = blocks(), ns = nseg_;
  for (auto& b : block_slots_) {
    b.f = ForceStats{};
    b.drift = DriftStats{};
  }
  double* a[3] = {p_.a[0].data(), p_.a[1].data(), p_.a[2].data()};
  const double M = moved_bound_;
  const FreeFlight ffs = free_flight_at(cur_step_);
  const FreeFlight* ff = sc_.free_flight ? &ffs : nullptr;
  const std::int64_t woke_steps = cur_step_ - idle_step_;
  const bool drift_woken = woke_from < wake_ && woke_steps > 0;
  char* tok = tokens_.get();
  char* ghosts = tok + nb;
  char* hs = tok + nb + 1;  // the halo's stages: left packed, right packed, posted
  const std::uint32_t* dp = dep_.data();
  double t_post = 0, t_wait0 = 0;
  // runs one task's body, charged to kind (0 force, 1 integrate, 2 comm) on the thread that runs it
  // (tasks.order_seed with threads: each task first pauses 0-15 us, pseudo-randomly, so that the tasks run in many
  // orders; a check of the dependencies, not a mode to run in)
  const bool jitter = sc_.task_order_seed != 0 && threads_ > 1;
  // body's seconds charged to kind on the running thread (also for work done inside another task)
  auto charged = [this](int kind, auto&& body) {
    ThreadSlot& ts = thread_slots_[static_cast<std::size_t>(omp_get_thread_num())];
    const double t0 = omp_get_wtime();
    body();
    const double dt = omp_get_wtime() - t0;
    ts.busy += dt;
    ts.kind[kind] += dt;
  };
  auto timed = [this, jitter, &charged](int kind, auto&& body) {
    ThreadSlot& ts = thread_slots_[static_cast<std::size_t>(omp_get_thread_num())];
    if (jitter) {
      std::uint64_t r = (static_cast<std::uint64_t>(sc_.task_order_seed) + ts.executed) * 0x9e3779b97f4a7c15ull;
      r ^= (r >> 31) ^ static_cast<std::uint64_t>(cur_step_) * 0xbf58476d1ce4e5b9ull;
      const double until = omp_get_wtime() + 1e-6 * static_cast<double>((r >> 40) % 16);
      while (omp_get_wtime() < until) {
      }
    }
    charged(kind, body);
    ++ts.executed;
  };
  // after force(b): the interior segments it read count it off, and the last reader of one moves it on (the next
  // step's kick-drift, in this task; see readers_)
  auto moved_after = [&, this](int b) {
    const std::uint32_t d0 = dep_start_[static_cast<std::size_t>(b)], d1 = dep_start_[static_cast<std::size_t>(b) + 1];
    for (std::uint32_t k = d0; k < d1; ++k) {
      const int c = static_cast<int>(dp[k]);
      if (c >= ns || left_[static_cast<std::size_t>(c)].fetch_sub(1, std::memory_order_acq_rel) != 1) continue;
      charged(1, [&] { block_slots_[static_cast<std::size_t>(c)].drift = kick_drift_block<D, true>(c); });
    }
  };
  // with few segments a thread, the last reader of each is often the same task at the end of the phase, which would
  // then move them one after the other while the other threads wait: they keep their own tasks then
  const bool fuse = then_drift && ns >= 4 * threads_;
  if (fuse)
    for (int c = 0; c < ns; ++c)
      left_[static_cast<std::size_t>(c)].store(readers_[static_cast<std::size_t>(c)], std::memory_order_relaxed);
  auto force = [&, this](int b) {
    BlockSlot& bs = block_slots_[static_cast<std::size_t>(b)];
    ThreadSlot& ts = thread_slots_[static_cast<std::size_t>(omp_get_thread_num())];
    const int t = omp_get_thread_num();
    if (bs.last_thread >= 0) ts.compared += 1, ts.same += bs.last_thread == t ? 1 : 0;
    bs.last_thread = t;
    in_block(b, 0, wake_, [&](auto at, std::size_t i0, std::size_t i1) {
      compute_accel_at<D, F, decltype(at), true>(p_, nl_, law_, sc_.L, at, i0, i1, a, bs.f, M, ff);
    });
  };
  // the creation order of each phase's tasks: blocks in order, or shuffled (tasks.order_seed)
  std::vector<int>& ord = task_order_;
  ord.resize(static_cast<std::size_t>(nb));
  auto order = [&](int b0, int b1, std::uint64_t salt) {
    for (int b = b0; b < b1; ++b) ord[static_cast<std::size_t>(b)] = b;
    if (sc_.task_order_seed == 0) return;
    std::uint64_t z = static_cast<std::uint64_t>(sc_.task_order_seed) ^ (static_cast<std::uint64_t>(cur_step_) * 0x9e3779b97f4a7c15ull) ^ salt;
    for (int b = b1 - 1; b > b0; --b) {
      z += 0x9e3779b97f4a7c15ull;  // splitmix64
      std::uint64_t r = z;
      r = (r ^ (r >> 30)) * 0xbf58476d1ce4e5b9ull;
      r = (r ^ (r >> 27)) * 0x94d049bb133111ebull;
      r ^= r >> 31;
      std::swap(ord[static_cast<std::size_t>(b)], ord[static_cast<std::size_t>(b0) + r % static_cast<std::uint64_t>(b - b0 + 1)]);
    }
  };
  auto make = [&] {
    if (drift_woken) {
      order(0, nb, 1);
      for (int q = 0; q < nb; ++q) {
        const int b = ord[static_cast<std::size_t>(q)];
#pragma omp task default(shared) firstprivate(b) depend(inout : tok[b])
        timed(1, [&] { drift_block<D>(b, woke_from, wake_, woke_steps); });
      }
    }
    if (split) {
      for (int side = 0; side < 2; ++side) {
#pragma omp task default(shared) firstprivate(side) depend(iterator(int k = ns : nb), in : tok[k]) depend(out : hs[side])
        timed(2, [&] { slab_.gather_refresh(p_, with_v_, wake_, side); });
      }
#pragma omp task default(shared) depend(in : hs[0], hs[1]) depend(out : hs[2])
      timed(2, [&] {
        slab_.post_refresh(p_.dim, with_v_, wake_);
        t_post = omp_get_wtime();
      });
    } else if (halo) {
#pragma omp task default(shared) depend(iterator(int k = ns : nb), in : tok[k]) depend(out : hs[2])
      timed(2, [&] {
        slab_.begin_update(p_, with_v_, wake_);
        t_post = omp_get_wtime();
      });
    }
    order(0, ns, 2);
    for (int q = 0; q < ns; ++q) {
      const int b = ord[static_cast<std::size_t>(q)];
      const std::uint32_t d0 = dep_start_[static_cast<std::size_t>(b)], d1 = dep_start_[static_cast<std::size_t>(b) + 1];
#pragma omp task default(shared) firstprivate(b) depend(iterator(std::uint32_t k = d0 : d1), in : tok[dp[k]])
      {
        timed(0, [&] { force(b); });
        if (fuse) moved_after(b);
      }
    }
    if (halo) {
#pragma omp task default(shared) depend(in : hs[2]) depend(out : ghosts[0])
      timed(2, [&] {
        t_wait0 = omp_get_wtime();
        slab_.end_update(p_);
      });
    }
    order(ns, nb, 3);
    for (int q = ns; q < nb; ++q) {
      const int b = ord[static_cast<std::size_t>(q)];
      const std::uint32_t d0 = dep_start_[static_cast<std::size_t>(b)], d1 = dep_start_[static_cast<std::size_t>(b) + 1];
#pragma omp task default(shared) firstprivate(b) depend(iterator(std::uint32_t k = d0 : d1), in : tok[dp[k]]) depend(in : ghosts[0])
      {
        timed(0, [&] { force(b); });
        if (fuse) moved_after(b);
      }
    }
    if (then_drift) {  // the next half step of the groups (and unfused segments): once every force and pack reading it is done
      const int first = fuse ? ns : 0;
      order(first, nb, 4);
      for (int q = first; q < nb; ++q) {
        const int b = ord[static_cast<std::size_t>(q)];
#pragma omp task default(shared) firstprivate(b) depend(inout : tok[b])
        timed(1, [&] { block_slots_[static_cast<std::size_t>(b)].drift = kick_drift_block<D, true>(b); });
      }
    }
  };
  std::array<double, 3> before{};
  for (const auto& ts : thread_slots_)
    for (int k = 0; k < 3; ++k) before[static_cast<std::size_t>(k)] += ts.kind[k];
  const double t0 = omp_get_wtime();
  if (omp_in_parallel()) {  // on the team's master (on_team): the others are waiting for tasks
    make();
#pragma omp taskwait
  } else if (threads_ > 1) {
#pragma omp parallel
#pragma omp single
    make();
  } else {
    make();  // outside a parallel region each task runs at once, in creation order (a valid order of the graph)
  }
  const double wall = omp_get_wtime() - t0;
  // the region's wall time split between the phases as its tasks' seconds were
  std::array<double, 3> busy{};
  double sum = 0;
  for (const auto& ts : thread_slots_)
    for (int k = 0; k < 3; ++k) busy[static_cast<std::size_t>(k)] += ts.kind[k];
  for (int k = 0; k < 3; ++k) sum += busy[static_cast<std::size_t>(k)] -= before[static_cast<std::size_t>(k)];
  const double f_int = sum > 0 ? busy[1] / sum : 0, f_comm = sum > 0 ? busy[2] / sum : 0;
  tm_.add(kIntegrate, wall * f_int);
  tm_.add(kComm, wall * f_comm);
  tm_.add(kForce, wall * (1.0 - f_int - f_comm));
  if (halo && t_wait0 > t_post) tm_.comm_hidden += t_wait0 - t_post;
  ++graph_steps_;
  graph_seconds_ += wall;
  if (then_drift) {
    fused_ds_ = merged_drift();
    fused_ready_ = true;
  }
  return merged_forces();
}

template <int D, bool Pending>
DriftStats Engine::kick_drift_block(int b) {
  double* x[3] = {p_.x[0].data(), p_.x[1].data(), p_.x[2].data()};
  double* v[3] = {p_.v[0].data(), p_.v[1].data(), p_.v[2].data()};
  const double* a[3] = {p_.a[0].data(), p_.a[1].data(), p_.a[2].data()};
  DriftStats ds;
  in_block(b, 0, wake_, [&](auto at, std::size_t i0, std::size_t i1) {
    if constexpr (std::is_same_v<decltype(at), Identity>) ds = kick_drift<D, Pending>(x, v, a, i0, i1, sc_.dt, sc_.L);
    else ds = kick_drift_at<D, Pending>(x, v, a, at, i0, i1, sc_.dt, sc_.L);
  });
  return ds;
}

template <int D, bool Pending>
DriftStats Engine::integrate_first() {
  Scoped s(tm_, kIntegrate);
  for_blocks([&](int b) { block_slots_[static_cast<std::size_t>(b)].drift = kick_drift_block<D, Pending>(b); });
  return merged_drift();
}

template <int D>
void Engine::integrate_second() {
  Scoped s(tm_, kIntegrate);
  double* v[3] = {p_.v[0].data(), p_.v[1].data(), p_.v[2].data()};
  const double* a[3] = {p_.a[0].data(), p_.a[1].data(), p_.a[2].data()};
  for_blocks([&](int b) {  // sleeping particles have a = 0: the awake parts only
    in_block(b, 0, wake_, [&](auto at, std::size_t i0, std::size_t i1) { kick<D>(v, a, i0, i1, sc_.dt, at); });
  });
}

// Explicit instantiations: loop<D, F> (engine.cpp) calls step_graph for each dimension and each contact flag set
// with_contact_flags dispatches (kernels/contact.hpp: a set added there needs its line here), decide<D> calls
// integrate_first, complete_step<D> integrate_second.
#define GRANULAR_STEP_GRAPH(F)                                                   \
  template ForceStats Engine::step_graph<2, F>(bool, int, bool);                 \
  template ForceStats Engine::step_graph<3, F>(bool, int, bool);
GRANULAR_STEP_GRAPH(0u)
GRANULAR_STEP_GRAPH(1u)
GRANULAR_STEP_GRAPH(2u)
GRANULAR_STEP_GRAPH(3u)
GRANULAR_STEP_GRAPH(4u)
GRANULAR_STEP_GRAPH(5u)
GRANULAR_STEP_GRAPH(6u)
GRANULAR_STEP_GRAPH(7u)
GRANULAR_STEP_GRAPH(9u)
GRANULAR_STEP_GRAPH(10u)
GRANULAR_STEP_GRAPH(11u)
GRANULAR_STEP_GRAPH(13u)
GRANULAR_STEP_GRAPH(14u)
GRANULAR_STEP_GRAPH(15u)
#undef GRANULAR_STEP_GRAPH
template DriftStats Engine::integrate_first<2, false>();
template DriftStats Engine::integrate_first<2, true>();
template DriftStats Engine::integrate_first<3, false>();
template DriftStats Engine::integrate_first<3, true>();
template void Engine::integrate_second<2>();
template void Engine::integrate_second<3>();

}  // namespace granular::detail
