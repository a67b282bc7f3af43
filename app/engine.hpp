// The run's engine (internal to app/): the class Engine, which holds one rank's state of a run and its step loop,
// and the small structs it shares between its files. Its members are defined by concept: engine.cpp (setup, the
// step loop, what is due), initial.cpp (the initial state), step_graph.cpp (a step's task graph, the kick-drift),
// active_set.cpp (blocks and wake buckets), rebuild.cpp, balance.cpp, diagnostics.cpp, report.cpp.
#pragma once
#include <mpi.h>
#include <omp.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <memory>
#include <string>
#include <vector>
#include <nlohmann/json.hpp>

#include "app/analysis.hpp"
#include "app/scene.hpp"
#include "app/simulation.hpp"
#include "app/timers.hpp"
#include "comm/collective.hpp"
#include "comm/placement.hpp"
#include "comm/slab.hpp"
#include "io/report.hpp"
#include "kernels/cells.hpp"
#include "kernels/force.hpp"
#include "kernels/integrate.hpp"

namespace granular::detail {

using json = nlohmann::json;

// What one block's tasks of a step report, on its own cache line: its force task's statistics, its kick-drift's,
// and the thread that ran its force task last (task statistics; -1 after a rebuild renumbered the blocks).
struct alignas(64) BlockSlot {
  ForceStats f;
  DriftStats drift;
  int last_thread = -1;
};
// Per thread, on its own cache line: the tasks it ran and their seconds, and of its block force tasks how many ran
// where that block's ran the step before (of those that had a step before).
struct alignas(64) ThreadSlot {
  double busy = 0;
  double kind[3] = {0, 0, 0};  // of busy: force, integrate, comm
  std::uint64_t executed = 0, same = 0, compared = 0;
};

// Wake buckets: a particle whose nearest list neighbour was at distance r at the rebuild cannot touch anything
// while the displacement bound M (moved_bound_) stays below g = (r - 2R) / (1 + s): its neighbours moved at most
// M, and asleep it moved by exactly its own step w each step, at most s M with s = w / u (M grows by at least u =
// least_step_ a step; s <= 1). Bucket k holds g in [k h, (k + 1) h), h = skin / (2 K), and wakes when M >= k h;
// bucket K holds the particles with an empty list or with g >= K h, which never wake before the next rebuild (the
// lists expire first).
constexpr int kWakeBuckets = 16;

// One step's decision, taken by all ranks together after its kick-drift (one max over the ranks): whether any
// particle went non-finite, the largest step length (the displacement bound grows by its root, or by least_step_
// if that is more), the largest overlap of the last force evaluation, and the outside reasons to stop or
// checkpoint (a signal, and rank 0's wall clock).
struct StepDecision {
  double step2 = 0, max_overlap = 0;
  bool non_finite = false, signal = false, ckpt_wall = false, budget = false;
  void reduce(MPI_Comm comm) {
    double v[6] = {step2, max_overlap, non_finite ? 1.0 : 0.0, signal ? 1.0 : 0.0, ckpt_wall ? 1.0 : 0.0,
                   budget ? 1.0 : 0.0};
    comm::all_reduce(comm, v, 6, comm::Reduce::Max);
    step2 = v[0], max_overlap = v[1];
    non_finite = v[2] > 0, signal = v[3] > 0, ckpt_wall = v[4] > 0, budget = v[5] > 0;
  }
};

// What a restart gives the engine: the checkpoint's particles (this rank's part) and counters.
struct RestartState {
  Particles particles;
  std::int64_t step = 0, rebuilds = 0;
  std::string note;  // report.json's restart line
};

class Engine {
 public:
  Engine(MPI_Comm comm, Scene sc, const RunOptions& opt);
  Engine(MPI_Comm comm, Scene sc, const RunOptions& opt, RestartState restart);

  int run();

 private:
  void init_lattice();
  // initial.from: the file's particles, each rank a block (io/initial_state.hpp); the first rebuild migrates them.
  void init_from_file();
  // A state file whose particles overlap deeper than stability.max_overlap at t = 0 is bad input (the step loop
  // would stop at once with exit 3 and blame the time step).
  void check_start_overlap(double local_max_overlap);
  bool from_file_ = false;
  // accel_live: a must survive (the restart's first rebuild, whose a comes from the checkpoint). Otherwise a is
  // dead (every rebuild in the loop comes between the kick-drift and the force evaluation, which writes the awake
  // particles' a; the rebuild zeroes the sleepers'), so the sorts skip it and use its storage as their scratch.
  // step2: the global largest squared step of this step's decision (StepDecision), or negative where none was made
  // (the first rebuild): its root is the adaptive skin's u and least_step_.
  void rebuild(std::int64_t step, bool accel_live, double step2 = -1.0);
  // The blocks of the next interval (see kWakeBuckets) and the blocks each block's force task reads.
  void cut_blocks(std::vector<std::uint16_t>& wake_key, bool accel_live);
  void find_block_deps();
  // Brings the idle particles' positions to `step` (see drift_idle); idempotent, changes no bit of the trajectory.
  void catch_up(std::int64_t step);
  void drift_buckets(int k0, int k1, std::int64_t step);
  template <int D>
  void drift_block(int b, int k0, int k1, std::int64_t steps);
  template <int D, unsigned F>
  int loop();
  template <int D>
  StepDecision decide(std::int64_t step);
  template <int D>
  void check_stability(std::int64_t step, const StepDecision& d);
  template <class Fn>
  void on_team(Fn&& fn);
  // The task graph of one step (see ARCHITECTURE.md): the drift of the buckets [woke_from, wake_) that woke at this
  // step, the ghost refresh (refresh: several ranks), the force per block, and with then_drift the next step's
  // kick-drift per block (its statistics in fused_ds_). Returns the force evaluation's statistics.
  template <int D, unsigned F>
  ForceStats step_graph(bool refresh, int woke_from, bool then_drift);
  bool fused_ready_ = false;
  DriftStats fused_ds_;
  // What is due at step s besides forces and the kick-drift: a sample at s, a checkpoint by the step or
  // simulated-time cadence at s, and (rank 0, wall clock now) the wall-clock checkpoint cadence and the budget.
  std::int64_t ckpt_index(std::int64_t s) const {
    return sc_.checkpoint_every > 0 ? static_cast<std::int64_t>(std::floor(static_cast<double>(s) * sc_.dt / sc_.checkpoint_every + 1e-9)) : 0;
  }
  bool sample_due(std::int64_t s) const { return next_sample_ < samples_.size() && samples_[next_sample_] == s; }
  bool cadence_due(std::int64_t s) const {
    return (sc_.checkpoint_steps > 0 && s % sc_.checkpoint_steps == 0) || ckpt_index(s) > ckpt_index(s - 1);
  }
  bool ckpt_wall_due(double now) const { return sc_.checkpoint_wall > 0 && now - last_ckpt_wall_ >= sc_.checkpoint_wall; }
  bool budget_due(double now) const {
    return sc_.walltime > 0 &&
           now - wall0_ >= sc_.walltime - std::max(2.0 * last_ckpt_seconds_ + 0.5, 0.05 * sc_.walltime);
  }
  template <int D, bool Pending>
  DriftStats integrate_first();
  template <int D, bool Pending>
  DriftStats kick_drift_block(int b);
  // The kick-drift's statistics of this step: the sleepers' (constant since the rebuild) merged with each block's.
  DriftStats merged_drift() const {
    DriftStats all;
    all.step2 = idle_step2_;
    all.finite = idle_finite_;
    for (int b = 0; b < blocks(); ++b) {
      const DriftStats& d = block_slots_[static_cast<std::size_t>(b)].drift;
      all.step2 = std::max(all.step2, d.step2);
      all.finite = all.finite && d.finite;
    }
    return all;
  }
  ForceStats merged_forces() const {
    ForceStats st;
    for (int b = 0; b < blocks(); ++b) st.merge(block_slots_[static_cast<std::size_t>(b)].f);
    return st;
  }
  // The second half kick is deferred into the next step's first pass unless the full-step velocity is needed
  // (analysis, checkpoint, stop): this applies it now.
  template <int D>
  void complete_step() {
    if (pending_kick_) integrate_second<D>();
    pending_kick_ = false;
  }
  template <int D>
  void integrate_second();
  // The exact sum over the awake particles of what one(i, acc) adds for particle i: both energies use it.
  template <class One>
  comm::ExactAccumulator sum_over_awake(One one);
  double kinetic_energy();
  double elastic_energy();
  std::string state_hash();
  void sample(std::int64_t step);
  void write_checkpoint_now(std::int64_t step, const char* why);
  void finish(std::int64_t step, const std::string& stop_reason);
  void progress(std::int64_t step, bool force_line);
  json timers_json();
  json tasks_json();

  MPI_Comm comm_;
  Scene sc_;
  RunOptions opt_;
  ContactLaw law_;
  comm::Slab slab_;
  int rank_ = 0, size_ = 1, threads_ = 1;
  bool with_v_ = true, dissipative_ = true, pending_kick_ = false;
  Particles p_;
  NeighborLists nl_;
  // Bound on how far any particle moved since the last rebuild: the sum over steps of the largest step length
  // (an exact global max each step). It replaces per-particle positions at the rebuild: no x0 array to store or
  // stream, and in a dilute gas the fastest particle, moving straight, sets the rebuild interval either way.
  double moved_bound_ = 0;
  std::int64_t rebalances_ = 0;
  // balance.by = time (time_weight): compute seconds at the last check, smoothed seconds per unit of load (-1: none
  // yet); test_slow_: the factor on this rank's measure (opt_.hooks' slow_rank and slow_factor, a slow core)
  double bal_busy0_ = -1, bal_cost_ = -1;
  double test_slow_ = 1;
  std::uint32_t time_weight(const std::vector<std::uint32_t>& load);
  // The rank balancing of a rebuild (balance.cpp): when due, moves slab layers between the ranks before the migration.
  void rebalance_slabs();
  double imbalance_first_ = -1, imbalance_last_ = 1;  // load max/avg at the first balance check, latest
  // Blocks. Particles that cannot touch anything yet (an empty list, or a nearest list neighbour farther than twice
  // the displacement bound) feel no force: they leave the per-step work (force, kicks, drift) and move on their
  // straight line, caught up by catch_up() when positions are needed or when they wake (see kWakeBuckets). At each
  // rebuild the owned particles are cut into blocks of consecutive cells, the unit of every task:
  //  - interior segments (blocks 0 .. nseg_ - 1): the particles in no send range (on one rank, all), [in_b_, in_e_), cut by the work
  //    each is expected to need until the next rebuild, each segment stored sorted by wake bucket, so its awake ones
  //    are the dense run [ist(s, 0), ist(s, wake_));
  //  - boundary groups (blocks nseg_ ..): the particles of the send ranges, which stay in place (they are the send
  //    lists), as index lists sorted by bucket: group g's awake ones are bnd_[bst(g, 0), bst(g, wake_)).
  // A block's particles and most of their neighbours are one stretch of memory, which the runtime can keep on one
  // core from step to step.
  int nseg_ = 1, nbg_ = 1;
  int blocks() const { return nseg_ + nbg_; }
  void set_blocks(int nseg, int nbg) {
    nseg_ = nseg;
    nbg_ = nbg;
    in_start_.assign(static_cast<std::size_t>(nseg_) * (kWakeBuckets + 1) + 1, 0);
    bnd_start_.assign(static_cast<std::size_t>(nbg_) * (kWakeBuckets + 1) + 1, 0);
    block_slots_.assign(static_cast<std::size_t>(blocks()), BlockSlot{});
    dep_start_.assign(static_cast<std::size_t>(blocks()) + 1, 0);
    dep_.clear();
    readers_.assign(static_cast<std::size_t>(blocks()), 0);
    left_.reset(new std::atomic<int>[static_cast<std::size_t>(blocks())]);
    tokens_.reset(new char[static_cast<std::size_t>(blocks()) + 4]);
  }
  std::size_t in_b_ = 0, in_e_ = 0;
  std::vector<std::size_t> in_start_;   // ist(s, k) = in_start_[s (K + 1) + k]; ist(s, K + 1) = ist(s + 1, 0)
  std::vector<std::size_t> bnd_start_;  // bst(g, k) = bnd_start_[g (K + 1) + k]
  std::size_t bst(int g, int k) const { return bnd_start_[static_cast<std::size_t>(g) * (kWakeBuckets + 1) + k]; }
  std::size_t ist(int seg, int k) const { return in_start_[static_cast<std::size_t>(seg) * (kWakeBuckets + 1) + k]; }
  std::vector<std::uint32_t> bnd_;
  // position in bnd_ -> particle index, for the kernels' Idx parameter
  auto bnd_at() const {
    const std::uint32_t* bp = bnd_.data();
    return [bp](std::size_t q) { return static_cast<std::size_t>(bp[q]); };
  }
  // Calls f(at, i0, i1) for block b's particles of buckets [k0, k1): at maps a position in [i0, i1) to a particle
  // index (Identity for a segment's dense run, bnd_at() for a boundary group's list). The one way to visit work.
  template <class Fn>
  void in_block(int b, int k0, int k1, Fn&& f) const {
    if (b < nseg_) f(Identity{}, ist(b, k0), ist(b, k1));
    else f(bnd_at(), bst(b - nseg_, k0), bst(b - nseg_, k1));
  }
  // f(b) for every block, a task each (kernels/task_loop.hpp: on the team's master inside on_team, else in a
  // region of its own).
  template <class Fn>
  void for_blocks(Fn&& f) {
    task_loop(blocks(), f);
  }
  // The force task of block b reads the positions of the blocks dep_[dep_start_[b] .. dep_start_[b + 1]) (itself
  // among them: the blocks of its particles' list neighbours) and, for a boundary group on several ranks, the
  // ghosts. A task that writes a block's positions (its kick-drift, its sleepers' drift) names the block's token
  // inout; a force task names each block it reads in: so the graph orders them as the data needs, nothing more.
  std::vector<std::uint32_t> dep_start_, dep_;
  // readers_[c]: the force tasks that read block c. The step graph counts them down (left_), and the one that brings an
  // interior segment's count to zero runs its kick-drift in the same task: every read of its positions is done, and
  // its lines are still in cache from those forces, where a task of its own would run after the whole force phase
  // (with at least 4 segments a thread; with fewer, the segments keep their kick-drift tasks).
  std::vector<int> readers_;
  std::unique_ptr<std::atomic<int>[]> left_;
  std::unique_ptr<char[]> tokens_;  // [blocks()]: one per block; then the ghosts, and the halo's three stages
  std::vector<BlockSlot> block_slots_;
  std::vector<ThreadSlot> thread_slots_;
  std::vector<int> task_order_;  // the creation order of a phase's tasks (step_graph)
  std::uint64_t graph_steps_ = 0;
  double graph_seconds_ = 0;
  int wake_ = 0;                // buckets [0, wake_) are awake
  double wake_h_ = 0;           // bucket width in units of moved_bound_
  std::int64_t idle_step_ = 0;  // the step the sleeping particles' stored positions belong to
  // The free-flight gate (kernels/force.hpp FreeFlight): per list entry (nl_.flight, set with the gaps), the force
  // evaluations after the rebuild at built_step_ before which its pair cannot touch while neither end has had a
  // contact; per owned particle, whether it has had one (ghosts: 1, never free). cur_step_: the step of the force
  // evaluation under way.
  std::vector<std::uint8_t> touched_;
  std::vector<std::uint16_t> fly_until_;  // per owned particle: the least free-flight steps of its entries
  std::int64_t built_step_ = 0, cur_step_ = 0;
  // The rounding margin of the displacement bound M: it covers the rounding of M's sum and of the distances it is
  // compared with, in the gap bounds and in the Verlet criterion alike.
  double bound_margin() const { return 1e-9 * sc_.R; }
  // The lists stay complete while no particle can have moved half their skin since they were built (less the margin).
  bool lists_expire(double M) const { return M > 0.5 * skin_ - bound_margin(); }
  // The skin of the lists the last rebuild built (choose_skin): at most neighbor.skin, for which the cells and the
  // ghost layers are cut, so any value covers the pairs the lists need; the same value on every rank.
  double skin_ = 0;
  double choose_skin(double u) const;
  // The least growth of M per step until the next rebuild: the longest step at the rebuild (see rebuild). M grows
  // by the step's longest step or by this, whichever is more, so M >= k least_step_ after k steps.
  double least_step_ = 0;
  // the gate's view for the force evaluation at `step`
  FreeFlight free_flight_at(std::int64_t step) {
    FreeFlight f;
    if (!sc_.free_flight) return f;
    f.steps = nl_.flight.data();
    f.until = fly_until_.data();
    f.nlocal = p_.nlocal;
    f.touched = touched_.data();
    f.since = static_cast<std::uint32_t>(std::min<std::int64_t>(step - built_step_, 65535));
    return f;
  }
  double idle_step2_ = 0;       // the largest squared step length of those asleep at the rebuild (constant)
  bool idle_finite_ = true;
  // per wake bucket k >= 1, the exact sum of v^2 of its particles, taken when they went to sleep at the rebuild:
  // a sleeper's v does not change until it wakes, so kinetic_energy adds these for the buckets still asleep
  std::vector<comm::ExactAccumulator> sleep_v2_;
  double active_count_ = 0, owned_count_ = 0;  // sums over steps of awake and owned particles (report.json)
  std::size_t awake() const { return awake_at(wake_); }
  std::size_t awake_at(int level) const {
    std::size_t n = 0;
    for (int s = 0; s < nseg_; ++s) n += ist(s, level) - ist(s, 0);
    for (int g = 0; g < nbg_; ++g) n += bst(g, level) - bst(g, 0);
    return n;
  }
  // After the displacement bound grew: the buckets that may touch something now join the awake (the step graph
  // drifts them first). Returns the old level.
  int wake();

  std::vector<std::uint32_t> sort_order_;  // the cell sort's order, then the wake partition's (freed after it)
  std::vector<double> sort_scratch_;
  Timers tm_;
  std::int64_t step0_ = 0, rebuilds_ = 0;
  double wall0_ = 0, last_ckpt_wall_ = 0, last_ckpt_seconds_ = 0, last_progress_ = 0;
  std::string last_checkpoint_;
  ForceStats fstats_;  // of the latest force evaluation
  double max_overlap_run_ = 0;
  std::vector<std::int64_t> samples_;
  std::size_t next_sample_ = 0;
  std::unique_ptr<Analyzer> analyzer_;
  std::vector<std::string> columns_, analysis_columns_;
  std::vector<double> series_t_, series_E_;
  std::vector<std::vector<double>> analysis_rows_;
  SeriesWriter series_;
  double E_initial_ = NAN, E_last_ = NAN, E_prev_sample_ = NAN, Eel_initial_ = NAN, Eel_last_ = NAN;
  MeasuredRestitution measured_;
  ExactRestitution exact_;
  std::string out_;
  bool restarted_ = false;
  std::string restart_note_;
  comm::Placement placement_;
};

}  // namespace granular::detail
