#include "app/simulation.hpp"

#include <omp.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <fmt/core.h>
#include <memory>
#include <thread>
#include <type_traits>
#include <nlohmann/json.hpp>

#include "app/admission.hpp"
#include "app/analysis.hpp"
#include "app/timers.hpp"
#include "comm/collective.hpp"
#include "comm/placement.hpp"
#include "comm/slab.hpp"
#include "io/checkpoint.hpp"
#include "io/outdir.hpp"
#include "io/initial_state.hpp"
#include "io/report.hpp"
#include "kernels/cells.hpp"
#include "kernels/fit.hpp"
#include "kernels/force.hpp"
#include "kernels/hash.hpp"
#include "kernels/integrate.hpp"
#include "kernels/rng.hpp"
#include "kernels/team.hpp"

#ifndef GRANULAR_VERSION
#define GRANULAR_VERSION "0.1.0"
#endif

namespace granular {

namespace {

constexpr double kPi = 3.14159265358979323846;
volatile std::sig_atomic_t g_signal = 0;
extern "C" void on_signal(int s) { g_signal = s; }

// Collective: whether a stop signal reached any rank before the first step. Then nothing of the run's state
// exists to checkpoint and nothing has been written but the folder and its lock, so the run just ends (exit 0)
// and says so; the input (scene, checkpoint) is only ever read.
bool stopped_before_start(MPI_Comm comm, const char* during) {
  int mine = g_signal, any = 0;
  comm::check_mpi(MPI_Allreduce(&mine, &any, 1, MPI_INT, MPI_MAX, comm), "signal check");
  if (!any) return false;
  int rank = 0;
  MPI_Comm_rank(comm, &rank);
  if (rank == 0)
    std::fprintf(stderr, "stopped by %s before the run started (during %s): no step taken, nothing written\n",
                 any == SIGTERM ? "SIGTERM" : any == SIGUSR1 ? "SIGUSR1" : "a signal", during);
  return true;
}

using json = nlohmann::json;

// Enskog pair correlation at contact: Carnahan-Starling in 3D, Henderson in 2D.
double chi_contact(double alpha, int dim) {
  return dim == 3 ? (1.0 - alpha / 2.0) / std::pow(1.0 - alpha, 3) : (1.0 - 7.0 * alpha / 16.0) / std::pow(1.0 - alpha, 2);
}
// Enskog collision frequency per particle at temperature T (T = m <v_k^2>).
double collision_frequency(const Scene& sc, double T) {
  const double n = static_cast<double>(sc.particles) / std::pow(sc.L, sc.dim);
  const double chi = chi_contact(sc.alpha, sc.dim);
  return sc.dim == 3 ? 16.0 * std::sqrt(kPi) * n * sc.R * sc.R * chi * std::sqrt(T / sc.mass)
                     : 4.0 * sc.R * n * chi * std::sqrt(kPi * T / sc.mass);
}
// Energy lost per collision in units of the normal relative energy (docs/PHYSICS.md): (1 - r_n^2) + w (1 - r_s^2),
// w the flux-weighted ratio of the tangential to the normal relative energy: 1 in 3D (two tangential axes), 1/2 in
// 2D (one). With contact.clamp, r_n and r_s are the clamped model's (Scene::exact).
double eps_loss(const Scene& sc) {
  const auto e = sc.exact();
  const double w = sc.dim == 2 ? 0.5 : 1.0;
  return (1.0 - e.normal * e.normal) + w * (1.0 - e.tangential * e.tangential);
}
// Haff time t0 (T = T_s / (1 + t/t0)^2): t0 = 2 d / (eps omega(T_s)); docs/PHYSICS.md.
double haff_t0(const Scene& sc, double T) { return 2.0 * sc.dim / (eps_loss(sc) * collision_frequency(sc, T)); }

double peak_rss_bytes() {
  struct rusage ru {};
  getrusage(RUSAGE_SELF, &ru);
  return static_cast<double>(ru.ru_maxrss) * 1024.0;
}

std::vector<std::int64_t> sample_steps(const Scene& sc) {
  std::vector<std::int64_t> s{0};
  const int n = sc.samples;
  for (int k = 0; k < n; ++k) {
    double t;
    if (sc.spacing == "log" && sc.t_first < sc.t_end)
      t = sc.t_first * std::pow(sc.t_end / sc.t_first, n > 1 ? static_cast<double>(k) / (n - 1) : 1.0);
    else
      t = sc.t_end * (k + 1.0) / n;
    s.push_back(std::clamp<std::int64_t>(std::llround(t / sc.dt), 1, sc.steps));
  }
  s.push_back(sc.steps);
  std::sort(s.begin(), s.end());
  s.erase(std::unique(s.begin(), s.end()), s.end());
  return s;
}

// Cuts positions [0, n) into T consecutive parts of about equal total weight(q): cuts[t] is the first position
// whose weight before it reaches total * t / T (by count when every weight is 0); cuts[0] = 0, cuts[T] = n.
// On the threads: the sums of fixed blocks in parallel, then each cut found in its block (the same cuts as one
// pass from the start).
template <class Weight>
std::vector<std::size_t> weighted_cuts(std::size_t n, Weight weight, std::size_t T) {
  std::vector<std::size_t> cuts(T + 1, n);
  cuts[0] = 0;
  if (T <= 1) return cuts;
  const std::size_t B = std::max<std::size_t>(64 * static_cast<std::size_t>(omp_get_max_threads()), T);
  std::vector<std::uint64_t> before(B + 1, 0);  // weight before block c's first position, after the prefix sum
  auto block = [&](std::size_t c) { return n * c / B; };
#pragma omp parallel for schedule(static)
  for (std::size_t c = 0; c < B; ++c) {
    std::uint64_t sum = 0;
    for (std::size_t q = block(c); q < block(c + 1); ++q) sum += weight(q);
    before[c + 1] = sum;
  }
  for (std::size_t c = 0; c < B; ++c) before[c + 1] += before[c];
  const std::uint64_t total = before[B];
  // q reaches cut t when (weight before q) T >= total t (by count: q T >= n t); the least such q < n
  auto reached = [&](std::uint64_t acc, std::size_t q, std::size_t t) {
    return total > 0 ? acc * T >= total * t : q * T >= n * t;
  };
  std::size_t c = 0;
  for (std::size_t t = 1; t < T; ++t) {
    while (c + 1 < B && !reached(before[c + 1], block(c + 1), t)) ++c;  // the cut is in block c or at its end
    std::uint64_t acc = before[c];
    std::size_t q = block(c);
    while (q < n && !reached(acc, q, t)) acc += weight(q++);
    cuts[t] = q;
  }
  return cuts;
}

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
// while the displacement bound M (moved_bound_) stays below g = (r - 2R) / 2, since both particles moved at most
// M. Bucket k holds g in [k h, (k + 1) h), h = skin / (2 K), and wakes when M >= k h; bucket K holds the particles
// with an empty list, which never wake before the next rebuild.
constexpr int kWakeBuckets = 16;

// One step's decision, taken by all ranks together after its kick-drift (one max over the ranks): whether any
// particle went non-finite, the largest step length (the displacement bound grows by its root), the largest overlap
// of the last force evaluation, and the outside reasons to stop or checkpoint (a signal, and rank 0's wall clock).
struct StepDecision {
  double step2 = 0, max_overlap = 0;
  bool non_finite = false, signal = false, ckpt_wall = false, budget = false;
  void reduce(MPI_Comm comm) {
    double v[6] = {step2, max_overlap, non_finite ? 1.0 : 0.0, signal ? 1.0 : 0.0, ckpt_wall ? 1.0 : 0.0,
                   budget ? 1.0 : 0.0};
    comm::max_over_ranks(comm, v, 6);
    step2 = v[0], max_overlap = v[1];
    non_finite = v[2] > 0, signal = v[3] > 0, ckpt_wall = v[4] > 0, budget = v[5] > 0;
  }
};

class Engine {
 public:
  Engine(MPI_Comm comm, Scene sc, const RunOptions& opt)
      : comm_(comm), sc_(std::move(sc)), opt_(opt), law_(sc_.law()), slab_(comm, sc_.dim, sc_.L, 2.0 * sc_.R + sc_.skin, sc_.particles) {
    MPI_Comm_rank(comm_, &rank_);
    MPI_Comm_size(comm_, &size_);
    threads_ = omp_get_max_threads();
    thread_slots_.resize(static_cast<std::size_t>(threads_));
    set_blocks(threads_, 1);
    p_.dim = sc_.dim;
    with_v_ = (law_.flags() & (kNormalDamping | kTangentialDamping)) != 0;
    dissipative_ = with_v_;
    // test hook "who:factor" (a slower core, for the tests): the measure of rank `who` times factor
    const char* e = std::getenv("GRANULAR_TEST_SLOW_RANK");
    int who = -1;
    double f = 1;
    if (e && std::sscanf(e, "%d:%lf", &who, &f) == 2 && f > 0 && who == rank_) test_slow_ = f;
  }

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
  void rebuild(std::int64_t step, bool accel_live);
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

 public:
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
  // yet); GRANULAR_TEST_SLOW_RANK=r:f scales rank r's measure by f (a slow core, for the tests)
  double bal_busy0_ = -1, bal_cost_ = -1;
  double test_slow_ = 1;
  std::uint32_t time_weight(const std::vector<std::uint32_t>& load);
  double imbalance_first_ = -1, imbalance_last_ = 1;  // load max/avg at the first balance check, latest
  // Blocks. Particles that cannot touch anything yet (an empty list, or a nearest list neighbour farther than twice
  // the displacement bound) feel no force: they leave the per-step work (force, kicks, drift) and move on their
  // straight line, caught up by catch_up() when positions are needed or when they wake (see kWakeBuckets). At each
  // rebuild the owned particles are cut into blocks of consecutive cells, the unit of every task:
  //  - interior segments (blocks 0 .. nseg_ - 1): the particles in no send range, [in_b_, in_e_), cut by the work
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
  // f(b) for every block, the blocks spread over the threads: as tasks on the team's master (on_team), else as a
  // parallel loop.
  template <class Fn>
  void for_blocks(Fn&& f) {
    const int nb = blocks();
    if (omp_in_parallel()) {
      for (int b = 0; b < nb; ++b) {
#pragma omp task default(shared) firstprivate(b)
        f(b);
      }
#pragma omp taskwait
      return;
    }
#pragma omp parallel for schedule(dynamic, 1)
    for (int b = 0; b < nb; ++b) f(b);
  }
  // The force task of block b reads the positions of the blocks dep_[dep_start_[b] .. dep_start_[b + 1]) (itself
  // among them: the blocks of its particles' list neighbours) and, for a boundary group on several ranks, the
  // ghosts. A task that writes a block's positions (its kick-drift, its sleepers' drift) names the block's token
  // inout; a force task names each block it reads in: so the graph orders them as the data needs, nothing more.
  std::vector<std::uint32_t> dep_start_, dep_;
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
  // The lists stay complete while no particle can have moved half the skin since they were built (less the margin).
  bool lists_expire(double M) const { return M > 0.5 * sc_.skin - bound_margin(); }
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

  std::vector<std::uint32_t> sort_order_;  // the cell sort's order, then the wake partition's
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
  // GRANULAR_TEST_SIGNAL_AT_STEP: rank 0 behaves as if SIGUSR1 arrived at that step (deterministic signal tests)
  std::int64_t test_signal_step_ = [] {
    const char* e = std::getenv("GRANULAR_TEST_SIGNAL_AT_STEP");
    return e ? std::atoll(e) : -1LL;
  }();
};

void Engine::init_lattice() {
  const std::int64_t N = sc_.particles;
  const int d = sc_.dim;
  const std::int64_t side = static_cast<std::int64_t>(std::ceil(std::pow(static_cast<double>(N), 1.0 / d) - 1e-9));
  const double a = sc_.L / static_cast<double>(side);
  // N need not be a perfect power: spread the N particles over the side^d sites (site = floor(id S / N)), so the
  // unused sites are scattered through the box instead of leaving its last layers empty. Every value is a function
  // of (seed, id). A particle's x index is the fastest-running digit of its site, so any block of ids spans the
  // whole box along x: each rank makes the particles whose x falls in its own slab instead (a pass over all ids
  // for x alone, then the rest for its own), and the first rebuild has nothing to migrate, no second copy.
  const double S = std::pow(static_cast<double>(side), d);
  auto site_of = [&](std::uint64_t id) {
    return static_cast<std::uint64_t>(std::floor(static_cast<double>(id) * (S / static_cast<double>(N))));
  };
  auto coordinate = [&](const CounterRng& pos, std::uint64_t ik, int k) {
    const double jitter = sc_.perturbation * (pos.uniform(k) - 0.5);
    return wrap((static_cast<double>(ik) + 0.5 + jitter) * a, sc_.L);
  };
  auto mine = [&](std::uint64_t id) {
    const CounterRng pos(sc_.seed, id, 1);
    return slab_.owner_of_x(coordinate(pos, site_of(id) % static_cast<std::uint64_t>(side), 0)) == rank_;
  };
  std::size_t n = 0;
  for (std::int64_t id = 0; id < N; ++id) n += mine(static_cast<std::uint64_t>(id));
  p_.reserve_total(n);
  p_.nlocal = n;
  p_.nghost = 0;
  const double sd = std::sqrt(sc_.sigma);
  std::size_t q = 0;
  for (std::int64_t idi = 0; idi < N && q < n; ++idi) {
    const std::uint64_t id = static_cast<std::uint64_t>(idi);
    if (!mine(id)) continue;
    const CounterRng pos(sc_.seed, id, 1), vel(sc_.seed, id, 2);
    std::uint64_t rem = site_of(id);
    for (int k = 0; k < d; ++k) {
      const std::uint64_t ik = rem % static_cast<std::uint64_t>(side);
      rem /= static_cast<std::uint64_t>(side);
      p_.x[k][q] = coordinate(pos, ik, k);
      p_.v[k][q] = sd * vel.normal(k);
      p_.a[k][q] = 0.0;
    }
    p_.id[q] = id;
    ++q;
  }
  // remove the total momentum exactly: the mean is an exact sum, the same bits on every decomposition
  for (int k = 0; k < d; ++k) {
    const double mean = comm::exact_sum(comm_, p_.v[k].data(), n) / static_cast<double>(N);
    for (std::size_t q = 0; q < n; ++q) p_.v[k][q] -= mean;
  }
}

void Engine::init_from_file() {
  const InitialStateHeader head = probe_initial_state(sc_.initial_from, sc_.dim);
  if (head.particles != sc_.particles || head.box != sc_.L)  // the scene took N and L from it (load_scene)
    throw InputError(fmt::format("initial.from {}: the file changed since the scene was read ({} particles, box {}; "
                                 "the scene has {}, {})",
                                 sc_.initial_from, head.particles, head.box, sc_.particles, sc_.L));
  read_initial_state(comm_, sc_.initial_from, sc_.dim, head, sc_.R, p_);
  from_file_ = true;
}

void Engine::check_start_overlap(double local_max_overlap) {
  double m = local_max_overlap;
  comm::check_mpi(MPI_Allreduce(&local_max_overlap, &m, 1, MPI_DOUBLE, MPI_MAX, comm_), "start overlap");
  if (m > sc_.max_overlap_fraction * sc_.R) {
    // a refused input leaves no results: the series this fresh run has just begun goes
    if (rank_ == 0) {
      std::error_code ec;
      std::filesystem::remove(out_ + "/series.csv", ec);
    }
    throw InputError(fmt::format("initial.from {}: particles overlap by {:.3g} R at the start, deeper than "
                                 "stability.max_overlap = {:g} R",
                                 sc_.initial_from, m / sc_.R, sc_.max_overlap_fraction));
  }
}

// Drifts the sleeping particles of buckets [k0, k1) from idle_step_ to step, block by block.
void Engine::drift_buckets(int k0, int k1, std::int64_t step) {
  const std::int64_t steps = step - idle_step_;
  if (steps <= 0) return;
  Scoped s(tm_, kIntegrate);
  for_blocks([&](int b) {
    if (sc_.dim == 3) drift_block<3>(b, k0, k1, steps);
    else drift_block<2>(b, k0, k1, steps);
  });
}

template <int D>
void Engine::drift_block(int b, int k0, int k1, std::int64_t steps) {
  double* x[3] = {p_.x[0].data(), p_.x[1].data(), p_.x[2].data()};
  const double* v[3] = {p_.v[0].data(), p_.v[1].data(), p_.v[2].data()};
  in_block(b, k0, k1, [&](auto at, std::size_t i0, std::size_t i1) { drift_idle<D>(x, v, at, i0, i1, steps, sc_.dt, sc_.L); });
}

void Engine::catch_up(std::int64_t step) {
  drift_buckets(wake_, kWakeBuckets + 1, step);
  idle_step_ = step;
}

int Engine::wake() {
  const int old = wake_;
  while (wake_ < kWakeBuckets && moved_bound_ >= wake_h_ * wake_) ++wake_;
  return old;
}

// balance.by = time: this rank's weight per unit of load, in 1/1024ths of the ranks' mean: its compute seconds
// (force + neighbor + integrate: no waits, no analysis or output) per unit of load since the last check, smoothed
// over checks (the mean of the new measure and the old weight's), so that a rank on a core that runs slower, or is
// shared, gets fewer layers. The first check has no measure: every rank 1024. The same on every rank (one Allgather,
// summed in rank order); the bits do not depend on it (the split never changes them).
std::uint32_t Engine::time_weight(const std::vector<std::uint32_t>& load) {
  const double busy = tm_.t[kForce] + tm_.t[kNeighbor] + tm_.t[kIntegrate];
  if (bal_busy0_ >= 0) {
    double L = 0;
    for (std::uint32_t w : load) L += w;
    const double c = (busy - bal_busy0_) * test_slow_ / std::max(L, 1.0);
    bal_cost_ = bal_cost_ < 0 ? c : 0.5 * (bal_cost_ + c);
  }
  bal_busy0_ = busy;
  std::vector<double> all(static_cast<std::size_t>(size_));
  comm::check_mpi(MPI_Allgather(&bal_cost_, 1, MPI_DOUBLE, all.data(), 1, MPI_DOUBLE, comm_), "balance by time");
  double sum = 0;
  for (double c : all) {
    if (!(c > 0)) return 1024;  // no measure yet (or none positive): all ranks alike
    sum += c;
  }
  return static_cast<std::uint32_t>(std::clamp(std::lround(1024.0 * bal_cost_ * size_ / sum), 256L, 4096L));
}

void Engine::rebuild(std::int64_t step, bool accel_live) {
  catch_up(step);
  {
    // A position changes only by the finite step of a finite velocity (the kick-drift's check), from checked
    // inputs; the cell sort would index with a non-finite one, so every rebuild makes sure first.
    const double* x[3] = {p_.x[0].data(), p_.x[1].data(), p_.x[2].data()};
    const std::size_t bad = first_non_finite(x, sc_.dim, p_.nlocal);
    std::unique_ptr<Error> e;
    if (bad < p_.nlocal)
      e = std::make_unique<UnstableError>(fmt::format(
          "step {} (t = {:.6g}): particle {} has a non-finite position ({}, {}, {}): the integration blew up; reduce "
          "run.dt (now {:g})",
          step, static_cast<double>(step) * sc_.dt, p_.id[bad], p_.x[0][bad], p_.x[1][bad],
          sc_.dim == 3 ? p_.x[2][bad] : 0.0, sc_.dt));
    comm::agree(comm_, e.get());
  }
  {
    Scoped s(tm_, kComm);
    // by time, also at the second rebuild: the first interval measured is enough to see unequal cores
    if (sc_.balance && size_ > 1 &&
        (rebuilds_ % sc_.balance_every == 0 || (sc_.balance_by_time && rebuilds_ == 1))) {
      double before = 1, after = 1;
      // load per particle: 1 + its list entries at the last build (the lists are in the current storage order)
      std::vector<std::uint32_t> load;
      if (sc_.balance_by_work && nl_.offset.size() == p_.nlocal + 1) {
        load.resize(p_.nlocal);
        for (std::size_t i = 0; i < p_.nlocal; ++i) load[i] = 1 + nl_.offset[i + 1] - nl_.offset[i];
      }
      if (sc_.balance_by_time) {
        const std::uint32_t q = time_weight(load);
        for (auto& w : load) w *= q;
      }
      const std::uint32_t* w = load.empty() ? nullptr : load.data();
      const bool moved = slab_.rebalance(p_, sc_.balance_threshold, &before, &after, w);
      if (moved) {
        ++rebalances_;
        if (rank_ == 0 && !opt_.quiet && std::getenv("GRANULAR_VERBOSE_BALANCE"))
          std::fprintf(stderr, "rebalance: %s max/avg %.3f -> %.3f\n",
                       sc_.balance_by_time ? "time" : w ? "work" : "particles", before, after);
      }
      if (imbalance_first_ < 0) imbalance_first_ = before;
      imbalance_last_ = after;
    }
    // The old lists are dead from here on (migration and the sort renumber the particles): freed before the sort,
    // so that they and its scratch are never held together (peak memory).
    nl_.entries_hint = nl_.index.size();
    std::vector<std::uint32_t>().swap(nl_.offset);
    std::vector<std::uint32_t>().swap(nl_.index);
    std::vector<float>().swap(nl_.gap);
    slab_.migrate(p_, moved_bound_);  // moved_bound_: every particle's displacement since the last build
  }
  {
    Scoped s(tm_, kNeighbor);
    sort_owned_by_cell(p_, slab_.grid(), sort_order_, sort_scratch_, accel_live, &nl_.cell_start);
    // and the sort's scratch (if a was live) goes before the lists are built: the partition allocates it again once
    // it has let the old copy of the lists go (with glibc keeping freed memory, from the heap: no page faults)
    std::vector<double>().swap(sort_scratch_);
  }
  {
    Scoped s(tm_, kComm);
    slab_.build_ghosts(p_, with_v_);
  }
  std::vector<std::uint32_t> lo, ls(kWakeBuckets + 2), ro, rs(kWakeBuckets + 2);  // the refresh order (below)
  {
    Scoped s(tm_, kNeighbor);
    index_cells(p_, slab_.grid(), slab_.n_left_ghosts(), nl_, true);
    build_neighbor_lists(p_, slab_.grid(), 2.0 * sc_.R + sc_.skin, nl_);
    if (size_ == 1) {
      // One rank is its own neighbour: every ghost is a copy of one of its own particles, with the same id and
      // coordinates (unshifted: min_image wraps every pair). The lists name the particle itself instead, so no
      // ghost copy has to be refreshed between rebuilds (the step graph has no halo on one rank), the lines
      // a step reads are the particles' own (a ghost copy would be written by one thread and read by another every
      // step), and the free-flight gate can judge those pairs as owned
      // ones. Same ids, so each list stays sorted by id; the same values, so the same bits.
      const std::size_t n = p_.nlocal;
      std::uint32_t* idx = nl_.index.data();
      const std::size_t m = nl_.index.size();
#pragma omp parallel for schedule(static)
      for (std::size_t q = 0; q < m; ++q)
        if (idx[q] >= n) idx[q] = static_cast<std::uint32_t>(slab_.ghost_source(idx[q], n));
    }
    std::vector<std::uint32_t>().swap(nl_.cell_start);  // the partition below reorders the particles: not needed
    moved_bound_ = 0;
    // Gap bounds of the list entries and wake buckets from each particle's nearest one (a margin of 1e-9 R covers the
    // rounding of r and M; the float is rounded down).
    // With neighbor.free_flight, also each entry's free-flight steps (kernels/force.hpp free_flight_steps): for j
    // owned, from the positions now and s = v dt (a particle with no contact keeps its v bit for bit: a = 0); 0 for a
    // ghost j (its copy is refreshed from elsewhere: no claim).
    const std::size_t n = p_.nlocal;
    wake_h_ = 0.5 * sc_.skin / kWakeBuckets;
    // per particle during this rebuild: (segment, bucket) of the interior ones, bucket of the boundary ones
    std::vector<std::uint16_t> wake_key(n);
    {
      EntryBounds eb;
      eb.two_r = 2.0 * sc_.R;
      eb.margin = bound_margin();
      eb.dt = sc_.dt;
      eb.flight = sc_.free_flight;
      const double rho = free_flight_radius(eb.two_r, sc_.L, sc_.dim);
      eb.rho2 = rho * rho;
      eb.wake_h = wake_h_;
      eb.buckets = kWakeBuckets;
      entry_bounds(p_, sc_.L, nl_, eb, wake_key.data());
    }
    in_b_ = std::min(slab_.send_left_end(), n);
    in_e_ = std::max(in_b_, slab_.send_right_begin());
    cut_blocks(wake_key, accel_live);
    if (size_ > 1) {  // (one rank refreshes no ghost: its lists name none, above)
      // each send range's particles by bucket, as positions in the range, for the ghost refresh of the awake
      // buckets only (stable counting sorts)
      auto by_bucket = [&](std::size_t b, std::size_t e, std::vector<std::uint32_t>& ord, std::vector<std::uint32_t>& starts) {
        std::fill(starts.begin(), starts.end(), 0u);
        for (std::size_t i = b; i < e; ++i) ++starts[wake_key[i] + 1u];
        for (int k = 0; k <= kWakeBuckets; ++k) starts[k + 1] += starts[k];
        ord.resize(starts[kWakeBuckets + 1]);
        std::vector<std::uint32_t> fill(starts.begin(), starts.end() - 1);
        for (std::size_t i = b; i < e; ++i) ord[fill[wake_key[i]]++] = static_cast<std::uint32_t>(i - b);
      };
      const std::size_t srb = std::min(slab_.send_right_begin(), n);
      by_bucket(0, std::min(slab_.send_left_end(), n), lo, ls);
      by_bucket(srb, n, ro, rs);
    }
    std::vector<std::uint16_t>().swap(wake_key);  // its last use: not held through the rest of the rebuild
    find_block_deps();
    wake_ = 1;
    // The sleeping particles have a = 0 (nothing within 2R + 2h, so no contact now) and add 0.0 to their velocity (as
    // the kick would: no -0.0 survives); each one's step length stays the same until it wakes.
    idle_step2_ = 0;
    idle_finite_ = true;
    sleep_v2_.assign(kWakeBuckets + 1, comm::ExactAccumulator{});
    // the largest step, the finite flag and the bucket sums reduced over the threads
#pragma omp parallel
    {
      double top = 0;
      bool finite = true;
      std::vector<comm::ExactAccumulator> v2sum(kWakeBuckets + 1);
      auto sleep = [&](std::size_t i, comm::ExactAccumulator& v2acc) {
        double s2 = 0, v2 = 0;
        for (int k = 0; k < sc_.dim; ++k) {
          p_.a[k][i] = 0.0;
          p_.v[k][i] += 0.0;
          const double st = p_.v[k][i] * sc_.dt;
          s2 += st * st;
          v2 += p_.v[k][i] * p_.v[k][i];  // as kinetic_energy sums it
        }
        v2acc.add(v2);
        if (!(s2 <= 1e300)) finite = false;
        top = s2 > top ? s2 : top;
      };
      const int nb = blocks();
#pragma omp for schedule(dynamic, 1) nowait
      for (int b = 0; b < nb; ++b)
        for (int k = 1; k <= kWakeBuckets; ++k)
          in_block(b, k, k + 1, [&](auto at, std::size_t i0, std::size_t i1) {
            for (std::size_t q = i0; q < i1; ++q) sleep(at(q), v2sum[k]);
          });
#pragma omp critical
      {
        idle_step2_ = top > idle_step2_ ? top : idle_step2_;
        idle_finite_ = idle_finite_ && finite;
        for (int k = 1; k <= kWakeBuckets; ++k) sleep_v2_[k].merge(v2sum[k]);
      }
    }
    idle_step_ = step;
    built_step_ = step;
    if (sc_.free_flight) {
      fly_until_.resize(n);
      const std::uint32_t* off = nl_.offset.data();
      const std::uint16_t* fl = nl_.flight.data();
#pragma omp parallel for schedule(static)
      for (std::size_t i = 0; i < n; ++i) {
        std::uint16_t m = 65535;
        for (std::uint32_t q = off[i]; q < off[i + 1]; ++q) m = fl[q] < m ? fl[q] : m;
        fly_until_[i] = m;
      }
      touched_.assign(p_.total(), 0);
      std::fill(touched_.begin() + static_cast<std::ptrdiff_t>(n), touched_.end(), std::uint8_t{1});
      if (accel_live)  // a restart's a is live: the particles with a != 0 have had their contact already
        for (std::size_t i = 0; i < n; ++i) {
          bool hit = false;
          for (int k = 0; k < sc_.dim; ++k) hit = hit || p_.a[k][i] != 0.0;
          if (hit) mark_touched(touched_.data(), off, nl_.index.data(), n, i);
        }
    }
    ++rebuilds_;
  }
  if (size_ == 1) return;
  Scoped c(tm_, kComm);
  slab_.set_refresh_order(std::move(lo), std::move(ls), std::move(ro), std::move(rs));
}

// The blocks of the interval that starts at this rebuild (see set_blocks). Interior segments: consecutive interior
// particles (cell order), about sc_.task_block each and at least one per thread, balanced by the work each particle is
// expected to need until the next rebuild: 1 + its list entries per step while awake, and bucket k is awake for
// about (K - k) / K of the interval (the displacement bound grows about linearly to K h); each segment then stored
// sorted by bucket (key: segment, bucket). Boundary groups: each send range cut by count into groups of about
// sc_.task_block, each an index list sorted by bucket. wake_key holds each particle's bucket on entry (then the
// interior ones' keys are spent; the boundary ones' stay, for the refresh order).
void Engine::cut_blocks(std::vector<std::uint16_t>& wake_key, bool accel_live) {
  const std::size_t n = p_.nlocal, blk = static_cast<std::size_t>(sc_.task_block);
  const std::size_t m = in_e_ - in_b_, nl = in_b_, nr = n - in_e_;
  auto count = [&](std::size_t k, std::size_t lo, std::size_t hi) {
    return static_cast<int>(std::clamp((k + blk - 1) / blk, lo, hi));
  };
  const int gl = count(nl, 1, 1024), gr = count(nr, 1, 1024);
  set_blocks(count(m, static_cast<std::size_t>(threads_), 2048), gl + gr);
  {
    const std::uint32_t* off = nl_.offset.data();
    const auto cuts = weighted_cuts(
        m,
        [&](std::size_t q) {
          const std::size_t i = in_b_ + q;
          return static_cast<std::uint64_t>(kWakeBuckets - wake_key[i]) * (1u + off[i + 1] - off[i]);
        },
        static_cast<std::size_t>(nseg_));
#pragma omp parallel for schedule(dynamic, 1)
    for (int seg = 1; seg < nseg_; ++seg)  // (segment 0 keeps its keys)
      for (std::size_t i = in_b_ + cuts[seg]; i < in_b_ + cuts[seg + 1]; ++i)
        wake_key[i] = static_cast<std::uint16_t>(wake_key[i] + seg * (kWakeBuckets + 1));
  }
  partition_by_key(p_, nl_, in_b_, in_e_, wake_key.data(), nseg_ * (kWakeBuckets + 1), in_start_.data(),
                   sort_order_, sort_scratch_, accel_live);
  std::vector<double>().swap(sort_scratch_);
  // the boundary particles (not permuted) by (group, bucket): a stable counting sort of [0, in_b_) then [in_e_, n)
  const std::size_t K1 = kWakeBuckets + 1, nkeys = static_cast<std::size_t>(nbg_) * K1;
  auto key = [&](std::size_t i) {
    const std::size_t g = i < in_b_ ? i * static_cast<std::size_t>(gl) / std::max<std::size_t>(nl, 1)
                                    : static_cast<std::size_t>(gl) + (i - in_e_) * static_cast<std::size_t>(gr) / std::max<std::size_t>(nr, 1);
    return g * K1 + wake_key[i];
  };
  std::size_t* starts = bnd_start_.data();
  std::fill(starts, starts + nkeys + 1, std::size_t{0});
  for (auto [b, e] : {std::pair{std::size_t{0}, in_b_}, std::pair{in_e_, n}})
    for (std::size_t i = b; i < e; ++i) ++starts[key(i) + 1];
  for (std::size_t k = 0; k < nkeys; ++k) starts[k + 1] += starts[k];
  bnd_.resize(starts[nkeys]);
  std::vector<std::size_t> fill(starts, starts + nkeys);
  for (auto [b, e] : {std::pair{std::size_t{0}, in_b_}, std::pair{in_e_, n}})
    for (std::size_t i = b; i < e; ++i) bnd_[fill[key(i)]++] = static_cast<std::uint32_t>(i);
}

// dep_ (see set_blocks): for each block, the blocks that hold its particles' owned list neighbours, itself
// included, in increasing order. Found from the lists, so it holds for any grid, decomposition and wrap.
void Engine::find_block_deps() {
  const std::size_t n = p_.nlocal;
  const int nb = blocks();
  std::vector<std::uint16_t> blk(n);
  for_blocks([&](int b) {
    in_block(b, 0, kWakeBuckets + 1, [&](auto at, std::size_t i0, std::size_t i1) {
      for (std::size_t q = i0; q < i1; ++q) blk[at(q)] = static_cast<std::uint16_t>(b);
    });
  });
  std::vector<std::vector<std::uint32_t>> deps(static_cast<std::size_t>(nb));
  const std::uint32_t* off = nl_.offset.data();
  const std::uint32_t* idx = nl_.index.data();
#pragma omp parallel
  {
    std::vector<char> seen(static_cast<std::size_t>(nb), 0);
#pragma omp for schedule(dynamic, 1)
    for (int b = 0; b < nb; ++b) {
      std::vector<std::uint32_t>& d = deps[static_cast<std::size_t>(b)];
      seen[static_cast<std::size_t>(b)] = 1;
      d.push_back(static_cast<std::uint32_t>(b));
      in_block(b, 0, kWakeBuckets + 1, [&](auto at, std::size_t i0, std::size_t i1) {
        for (std::size_t q = i0; q < i1; ++q) {
          const std::size_t i = at(q);
          for (std::uint32_t e = off[i]; e < off[i + 1]; ++e) {
            if (idx[e] >= n) continue;  // a ghost: the halo's token
            const std::uint16_t c = blk[idx[e]];
            if (!seen[c]) seen[c] = 1, d.push_back(c);
          }
        }
      });
      for (std::uint32_t c : d) seen[c] = 0;
      std::sort(d.begin(), d.end());
    }
  }
  dep_start_[0] = 0;
  for (int b = 0; b < nb; ++b)
    dep_start_[static_cast<std::size_t>(b) + 1] = dep_start_[static_cast<std::size_t>(b)] + static_cast<std::uint32_t>(deps[static_cast<std::size_t>(b)].size());
  dep_.resize(dep_start_[static_cast<std::size_t>(nb)]);
  for (int b = 0; b < nb; ++b)
    std::copy(deps[static_cast<std::size_t>(b)].begin(), deps[static_cast<std::size_t>(b)].end(), dep_.begin() + dep_start_[static_cast<std::size_t>(b)]);
}

// The step's task graph. One task per block for each of: the drift of its sleepers that woke at this step, its
// force, and (then_drift) the next step's kick-drift; on several ranks the ghost refresh as three tasks (pack the
// left send range, pack the right, post) and one that completes it. Dependencies (tokens, see dep_):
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
  double* x[3] = {p_.x[0].data(), p_.x[1].data(), p_.x[2].data()};
  double* v[3] = {p_.v[0].data(), p_.v[1].data(), p_.v[2].data()};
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
  auto timed = [this, jitter](int kind, auto&& body) {
    ThreadSlot& ts = thread_slots_[static_cast<std::size_t>(omp_get_thread_num())];
    if (jitter) {
      std::uint64_t r = (static_cast<std::uint64_t>(sc_.task_order_seed) + ts.executed) * 0x9e3779b97f4a7c15ull;
      r ^= (r >> 31) ^ static_cast<std::uint64_t>(cur_step_) * 0xbf58476d1ce4e5b9ull;
      const double until = omp_get_wtime() + 1e-6 * static_cast<double>((r >> 40) % 16);
      while (omp_get_wtime() < until) {
      }
    }
    const double t0 = omp_get_wtime();
    body();
    const double dt = omp_get_wtime() - t0;
    ts.busy += dt;
    ts.kind[kind] += dt;
    ++ts.executed;
  };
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
        timed(1, [&] { in_block(b, woke_from, wake_, [&](auto at, std::size_t i0, std::size_t i1) {
          drift_idle<D>(x, v, at, i0, i1, woke_steps, sc_.dt, sc_.L);
        }); });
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
      timed(0, [&] { force(b); });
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
      timed(0, [&] { force(b); });
    }
    if (then_drift) {  // the next step's first half: a block moves once every force that reads it is done
      order(0, nb, 4);
      for (int q = 0; q < nb; ++q) {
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

template <class One>
comm::ExactAccumulator Engine::sum_over_awake(One one) {
  comm::ExactAccumulator acc;
#pragma omp parallel
  {
    comm::ExactAccumulator mine;  // per thread, merged exactly
    const int nb = blocks();
#pragma omp for schedule(dynamic, 1) nowait
    for (int b = 0; b < nb; ++b)
      in_block(b, 0, wake_, [&](auto at, std::size_t i0, std::size_t i1) {
        for (std::size_t q = i0; q < i1; ++q) one(at(q), mine);
      });
#pragma omp critical
    acc.merge(mine);
  }
  return acc;
}

// Elastic energy stored in the contacts, (1/2) m k xi^2 per touching pair (k = s Y), each pair seen from both
// sides: an exact sum, so kinetic + elastic energy is conserved by an elastic gas up to the integrator's error.
// Only the awake particles' lists, and in them only the entries the force loop's gate lets through (gap <= M), can
// hold a contact (a touching pair has both ends awake); the others add nothing to the exact sum, so they are
// skipped, and the sleepers' positions need not be caught up for it.
double Engine::elastic_energy() {
  const double hL = 0.5 * sc_.L, M = moved_bound_;
  const comm::ExactAccumulator acc = sum_over_awake([&](std::size_t i, comm::ExactAccumulator& mine) {
    for (std::uint32_t q = nl_.offset[i]; q < nl_.offset[i + 1]; ++q) {
      if (static_cast<double>(nl_.gap[q]) > M) continue;
      const std::uint32_t j = nl_.index[q];
      double r2 = 0;
      for (int k = 0; k < sc_.dim; ++k) {
        const double d = min_image(p_.x[k][i] - p_.x[k][j], sc_.L, hL);
        r2 += d * d;
      }
      if (r2 < law_.two_r_sq) {
        const double xi = law_.two_r - std::sqrt(r2);
        mine.add(0.25 * law_.k * xi * xi);
      }
    }
  });
  return sc_.mass * acc.global(comm_);
}

// Exact, so it may be summed in any grouping: the awake particles now, the sleepers' buckets as they were summed
// when they went to sleep (their v has not changed since).
double Engine::kinetic_energy() {
  comm::ExactAccumulator acc = sum_over_awake([&](std::size_t i, comm::ExactAccumulator& mine) {
    double v2 = 0;
    for (int k = 0; k < sc_.dim; ++k) v2 += p_.v[k][i] * p_.v[k][i];
    mine.add(v2);
  });
  for (int k = std::max(wake_, 1); k <= kWakeBuckets; ++k) acc.merge(sleep_v2_[static_cast<std::size_t>(k)]);
  return 0.5 * sc_.mass * acc.global(comm_);
}

std::string Engine::state_hash() {
  HashLanes h;
  double w[6];
  for (std::size_t i = 0; i < p_.nlocal; ++i) {
    for (int k = 0; k < sc_.dim; ++k) {
      w[k] = p_.x[k][i];
      w[sc_.dim + k] = p_.v[k][i];
    }
    h.add(p_.id[i], w, 2 * sc_.dim);
  }
  std::uint64_t mine[2] = {h.a, h.b}, all[2] = {0, 0};
  comm::check_mpi(MPI_Allreduce(mine, all, 2, MPI_UINT64_T, MPI_SUM, comm_), "state hash");
  return fmt::format("{:016x}{:016x}", all[0], all[1]);
}

void Engine::sample(std::int64_t step) {
  if (analyzer_) catch_up(step);  // the energies need no sleeper's position (see elastic_energy)
  Scoped s(tm_, kAnalysis);
  const double t = static_cast<double>(step) * sc_.dt;
  const double E = kinetic_energy();
  const double E_el = elastic_energy();
  std::uint64_t c = fstats_.contacts, call = 0;
  double mo = fstats_.max_overlap, moall = 0;
  comm::check_mpi(MPI_Allreduce(&c, &call, 1, MPI_UINT64_T, MPI_SUM, comm_), "sample");
  comm::check_mpi(MPI_Allreduce(&mo, &moall, 1, MPI_DOUBLE, MPI_MAX, comm_), "sample");
  if (std::isnan(E_initial_)) E_initial_ = E;
  if (std::isnan(Eel_initial_)) Eel_initial_ = E_el;
  Eel_last_ = E_el;
  // A state file may start with contacts whose stored energy turns kinetic as they open: there the check is on the
  // total E + E_el (the lattice starts with none, and its check stays on E alone).
  const double E_chk = sc_.initial_from.empty() ? E : E + E_el;
  if (dissipative_ && sc_.check_energy && std::isfinite(E_prev_sample_) && E_chk > 1.05 * E_prev_sample_ + 1e-12 * E_initial_)
    throw UnstableError(fmt::format(
        "step {} (t = {:.6g}): the {} energy of a dissipative gas rose from {:.6g} to {:.6g}: the integration is "
        "unstable; reduce run.dt (now {:g}) or contact.stiffness",
        step, t, sc_.initial_from.empty() ? "kinetic" : "total (kinetic + elastic)", E_prev_sample_, E_chk, sc_.dt));
  E_prev_sample_ = E_chk;
  E_last_ = E;
  series_t_.push_back(t);
  series_E_.push_back(E);
  std::vector<double> arow;
  if (analyzer_) {
    const double* x[3] = {p_.x[0].data(), p_.x[1].data(), p_.x[2].data()};
    const double* v[3] = {p_.v[0].data(), p_.v[1].data(), p_.v[2].data()};
    Frame f = analyzer_->measure(x, v, p_.nlocal, t, step, E);
    if (sc_.fields) {
      Scoped io(tm_, kIO);
      analyzer_->write_frame(f);
    }
    arow = analyzer_->row(f);
    analysis_rows_.push_back(arow);
  }
  std::unique_ptr<Error> series_error;
  if (rank_ == 0) {
    std::vector<double> row{t, E};
    // E_k, E_f right after E (contract order), then contacts, max_overlap, then the rest of the analysis columns
    std::size_t q = 0;
    for (; q < analysis_columns_.size() && q < 2; ++q) row.push_back(arow[q]);
    row.push_back(static_cast<double>(call / 2));
    row.push_back(moall / sc_.R);
    row.push_back(E_el);
    for (; q < analysis_columns_.size(); ++q) row.push_back(arow[q]);
    row.push_back(static_cast<double>(step));
    try {
      series_.row(row);
    } catch (const Error& e) {
      series_error = std::make_unique<Error>(e);
    }
  }
  comm::agree(comm_, series_error.get());  // rank 0 writes: a failed row (disk full) ends every rank with exit 4
}

void Engine::write_checkpoint_now(std::int64_t step, const char* why) {
  catch_up(step);
  Scoped s(tm_, kIO);
  const double w0 = MPI_Wtime();
  CheckpointMeta m;
  m.step = step;
  m.time = static_cast<double>(step) * sc_.dt;
  m.dim = sc_.dim;
  m.box = sc_.L;
  m.particles = sc_.particles;
  m.scene_toml = sc_.resolved;
  m.seed = sc_.seed;
  m.rebuilds = rebuilds_;
  last_checkpoint_ = write_checkpoint(comm_, out_ + "/checkpoints", p_, m, sc_.keep);
  last_ckpt_seconds_ = MPI_Wtime() - w0;
  last_ckpt_wall_ = MPI_Wtime();
  if (rank_ == 0 && !opt_.quiet)
    std::fprintf(stderr, "%scheckpoint (%s) step %lld -> %s (%.2f s)\n", isatty(2) ? "\r\033[K" : "", why,
                 static_cast<long long>(step), last_checkpoint_.c_str(), last_ckpt_seconds_);
}

void Engine::progress(std::int64_t step, bool force_line) {
  if (rank_ != 0 || opt_.quiet) return;
  const double now = MPI_Wtime();
  const bool tty = isatty(2);
  const double every = tty ? 0.5 : sc_.progress_seconds;
  if (!force_line && now - last_progress_ < every) return;
  last_progress_ = now;
  const double el = now - wall0_;
  const double done = static_cast<double>(step - step0_);
  const double rate = el > 0 ? done / el : 0;
  const double eta = rate > 0 ? static_cast<double>(sc_.steps - step) / rate : 0;
  std::fprintf(stderr, "%st = %.4g / %.4g  step %lld / %lld  %.0f steps/s  %.3g particle-steps/s  ETA %.0f s%s",
               tty ? "\r\033[K" : "", static_cast<double>(step) * sc_.dt, sc_.t_end, static_cast<long long>(step),
               static_cast<long long>(sc_.steps), rate, rate * static_cast<double>(sc_.particles), eta,
               tty ? "" : "\n");
  if (tty && force_line) std::fprintf(stderr, "\n");
}

template <int D>
StepDecision Engine::decide(std::int64_t step) {
  const DriftStats ds = fused_ready_ ? fused_ds_ : pending_kick_ ? integrate_first<D, true>() : integrate_first<D, false>();
  fused_ready_ = false;
  pending_kick_ = false;
  if (step == test_signal_step_ && rank_ == 0) g_signal = SIGUSR1;  // test hook: a signal at a known step
  StepDecision d;
  d.step2 = ds.step2;
  d.non_finite = !ds.finite;
  d.max_overlap = fstats_.max_overlap;
  d.signal = g_signal != 0;
  if (rank_ == 0) {
    const double now = MPI_Wtime();
    d.ckpt_wall = ckpt_wall_due(now);
    d.budget = budget_due(now);
  }
  {
    Scoped s(tm_, kComm);
    d.reduce(comm_);
  }
  check_stability<D>(step, d);
  return d;
}

// The stability checks of a step (collective: every rank throws the same error): a non-finite position or velocity,
// an overlap beyond stability.max_overlap, a step longer than the skin.
template <int D>
void Engine::check_stability(std::int64_t step, const StepDecision& d) {
  const double t = static_cast<double>(step) * sc_.dt;
  if (d.non_finite) {
    std::unique_ptr<UnstableError> e;
    const double* xs[3] = {p_.x[0].data(), p_.x[1].data(), p_.x[2].data()};
    const double* vs[3] = {p_.v[0].data(), p_.v[1].data(), p_.v[2].data()};
    const std::size_t i = std::min(first_non_finite(xs, D, p_.nlocal), first_non_finite(vs, D, p_.nlocal));
    if (i < p_.nlocal)
      e = std::make_unique<UnstableError>(fmt::format(
          "step {} (t = {:.6g}): particle {} has a non-finite position or velocity (last force evaluation: max "
          "overlap {:.3g} R): the integration blew up; reduce run.dt (now {:g}, stability limit {:.3g})",
          step, t, p_.id[i], fstats_.max_overlap / sc_.R, sc_.dt, stability_limit_dt(exact_.omega0, exact_.b)));
    comm::agree(comm_, e.get());
    throw UnstableError(fmt::format("step {}: a non-finite value appeared", step));
  }
  if (d.max_overlap > sc_.max_overlap_fraction * sc_.R)
    throw UnstableError(fmt::format(
        "step {} (t = {:.6g}): an overlap of {:.3g} R exceeds stability.max_overlap = {:g} R: contacts are not "
        "resolved; reduce run.dt (now {:g}; {:.1f} steps per collision) or the impact speeds, or raise "
        "contact.stiffness",
        step, t, d.max_overlap / sc_.R, sc_.max_overlap_fraction, sc_.dt, exact_.t_coll / sc_.dt));
  if (d.step2 > sc_.skin * sc_.skin)
    throw UnstableError(fmt::format(
        "step {} (t = {:.6g}): a particle moved {:.3g} in one step, more than the neighbour skin {:g}: contacts "
        "would be missed; reduce run.dt (now {:g}) or raise neighbor.skin",
        step, t, std::sqrt(d.step2), sc_.skin, sc_.dt));
}

// Runs fn on the master thread inside one parallel region, the team's other threads waiting at its end, where they
// run the tasks fn creates: the steps between two rebuilds (or samples, checkpoints, stops) share one region, so a
// step costs its tasks and one taskwait, not a fork and a join. An exception leaves the region as a value and is
// thrown again outside it.
template <class Fn>
void Engine::on_team(Fn&& fn) {
  if (threads_ <= 1) {
    fn();
    return;
  }
  std::exception_ptr err;
#pragma omp parallel
#pragma omp master
  {
    try {
      fn();
    } catch (...) {
      err = std::current_exception();
    }
  }
  if (err) std::rethrow_exception(err);
}

// The step loop. Each step: the kick-drift (joined to the previous step's graph when nothing came between), the
// decision, the rebuild when the lists expire, the step's task graph, then what is due (sample, checkpoint, stop).
// The team runs the steps until one needs a rebuild or has something due: those run outside its region (their
// kernels have parallel loops of their own), and the team takes the loop up again after them.
template <int D, unsigned F>
int Engine::loop() {
  std::int64_t step = step0_;
  cur_step_ = step;
  if (!restarted_) fstats_ = step_graph<D, F>(false, wake_, false);  // a(0); a restart takes a from the checkpoint
  if (from_file_) check_start_overlap(fstats_.max_overlap);
  max_overlap_run_ = std::max(max_overlap_run_, fstats_.max_overlap);
  if (sample_due(step)) {
    sample(step);
    ++next_sample_;
  }
  StepDecision d;
  bool rebuilt = false, graph_pending = false;
  int woke_from = wake_;
  auto something_due = [&] { return sample_due(step) || d.signal || d.budget || (step < sc_.steps && (cadence_due(step) || d.ckpt_wall)); };
  while (step < sc_.steps || graph_pending) {
    bool rebuild_now = false;
    on_team([&] {
      for (;;) {
        if (!graph_pending) {
          ++step;
          d = decide<D>(step);
          moved_bound_ += std::sqrt(d.step2);
          cur_step_ = step;
          if (lists_expire(moved_bound_)) {
            rebuild_now = true;
            return;
          }
          woke_from = wake();
        }
        graph_pending = false;
        active_count_ += static_cast<double>(awake());
        owned_count_ += static_cast<double>(p_.nlocal);
        const bool due = something_due();
        // the next step's kick-drift joins this step's graph unless something needs this step's state first
        fstats_ = step_graph<D, F>(!rebuilt, woke_from, !due && step < sc_.steps);
        rebuilt = false;
        max_overlap_run_ = std::max(max_overlap_run_, fstats_.max_overlap);
        pending_kick_ = true;
        if (due || step == sc_.steps) return;
        progress(step, false);
      }
    });
    if (rebuild_now) {
      rebuild(step, false);
      rebuilt = graph_pending = true;
      woke_from = wake_;
      continue;
    }
    const bool ckpt_now = step < sc_.steps && (cadence_due(step) || d.ckpt_wall);
    complete_step<D>();
    if (sample_due(step)) {
      sample(step);
      ++next_sample_;
    }
    if (d.signal || d.budget) {
      write_checkpoint_now(step, d.signal ? "signal" : "wall-time budget");
      finish(step, d.signal ? "signal" : "walltime");
      return kExitOk;
    }
    if (ckpt_now) write_checkpoint_now(step, "cadence");
    progress(step, false);
  }
  if (sc_.checkpoint_at_end) write_checkpoint_now(step, "end of run");
  finish(step, "t_end");
  return kExitOk;
}

json Engine::timers_json() {
  json j;
  const double loop = MPI_Wtime() - wall0_;
  std::array<double, kPhases> mine = tm_.t;
  double known = 0;
  for (int q = 0; q < kOther; ++q) known += mine[q];
  mine[kOther] = std::max(0.0, loop - known);
  // the phases and the hidden comm time, reduced together: one min, max and sum over ranks
  std::array<double, kPhases + 1> all{}, mn{}, mx{}, sm{};
  std::copy(mine.begin(), mine.end(), all.begin());
  all[kPhases] = tm_.comm_hidden;
  MPI_Allreduce(all.data(), mn.data(), kPhases + 1, MPI_DOUBLE, MPI_MIN, comm_);
  MPI_Allreduce(all.data(), mx.data(), kPhases + 1, MPI_DOUBLE, MPI_MAX, comm_);
  MPI_Allreduce(all.data(), sm.data(), kPhases + 1, MPI_DOUBLE, MPI_SUM, comm_);
  for (int q = 0; q <= kPhases; ++q)
    j[q < kPhases ? phase_name(q) : "comm_hidden"] = {{"min", mn[q]}, {"avg", sm[q] / size_}, {"max", mx[q]}};
  return j;
}

// The task runtime's statistics (collective): tasks run, the seconds each thread of each rank spent in them, and the
// share of block force tasks that ran on the thread that ran that block's the step before (blocks are renumbered at
// each rebuild; the first step after one is not compared).
json Engine::tasks_json() {
  std::vector<std::uint64_t> c{0, 0, 0, graph_steps_};
  std::vector<double> busy;
  for (const auto& ts : thread_slots_) {
    c[0] += ts.executed;
    c[1] += ts.same;
    c[2] += ts.compared;
    busy.push_back(ts.busy);
  }
  comm::sum_counts(comm_, c);
  const auto per_rank = comm::all_gather(comm_, busy);
  const auto graph = comm::all_gather(comm_, {graph_seconds_});
  double gmax = 0;
  for (const auto& g : graph) gmax = std::max(gmax, g[0]);
  return {{"executed", c[0]},
          {"per_thread_busy_seconds", per_rank},
          {"same_thread_fraction", c[2] > 0 ? json(static_cast<double>(c[1]) / static_cast<double>(c[2])) : json(nullptr)},
          {"graph_seconds_max", gmax},
          {"graph_steps", c[3] / static_cast<std::uint64_t>(size_)},
          {"blocks_last", blocks()},
          {"block_particles", sc_.task_block},
          {"order_seed", sc_.task_order_seed}};
}

void Engine::finish(std::int64_t step, const std::string& stop_reason) {
  catch_up(step);
  const double wall = MPI_Wtime() - wall0_;
  if (sc_.snapshot && sc_.analysis) {
    Scoped s(tm_, kIO);
    double lo[3] = {0, 0, 0}, hi[3] = {sc_.L / 4, sc_.L / 4, sc_.L / 4};
    write_snapshot(comm_, out_ + "/snapshot.h5", p_, lo, hi, static_cast<double>(step) * sc_.dt);
  }
  const std::string hash = state_hash();
  if (opt_.final_hash) *opt_.final_hash = hash;
  if (opt_.final_state) {
    *opt_.final_state = p_;
    opt_.final_state->nghost = 0;
  }
  json timers = timers_json();
  const json tasks = tasks_json();
  long nloc = static_cast<long>(p_.nlocal), nmin = 0, nmax = 0, nsum = 0;
  MPI_Allreduce(&nloc, &nmin, 1, MPI_LONG, MPI_MIN, comm_);
  MPI_Allreduce(&nloc, &nmax, 1, MPI_LONG, MPI_MAX, comm_);
  MPI_Allreduce(&nloc, &nsum, 1, MPI_LONG, MPI_SUM, comm_);
  double rss = peak_rss_bytes(), rss_max = 0, rss_sum = 0;
  MPI_Allreduce(&rss, &rss_max, 1, MPI_DOUBLE, MPI_MAX, comm_);
  MPI_Allreduce(&rss, &rss_sum, 1, MPI_DOUBLE, MPI_SUM, comm_);
  double mo = max_overlap_run_, mo_all = 0;
  MPI_Allreduce(&mo, &mo_all, 1, MPI_DOUBLE, MPI_MAX, comm_);
  const auto cc = slab_.counters();
  std::uint64_t cnt[4] = {cc.ghost_messages, cc.ghost_bytes, cc.migrated, cc.migrate_bytes}, cnt_all[4];
  MPI_Allreduce(cnt, cnt_all, 4, MPI_UINT64_T, MPI_SUM, comm_);
  double act[2] = {active_count_, owned_count_}, act_all[2] = {0, 0};
  MPI_Allreduce(act, act_all, 2, MPI_DOUBLE, MPI_SUM, comm_);
  if (rank_ != 0) return;

  json r;
  r["version"] = GRANULAR_VERSION;
  r["scene"] = json::parse(sc_.resolved_json);
  r["scene_source"] = sc_.source;
  r["ranks"] = size_;
  r["threads"] = threads_;
  r["placement"] = {{"cpus_per_rank_min", placement_.min_cpus}, {"ranks_sharing_cpus", placement_.ranks_short}};
  r["particles"] = sc_.particles;
  r["steps"] = step;
  r["steps_this_run"] = step - step0_;
  r["time"] = static_cast<double>(step) * sc_.dt;
  r["stop_reason"] = stop_reason;
  r["wall_seconds"] = wall;
  r["particle_steps_per_second"] =
      wall > 0 ? static_cast<double>(sc_.particles) * static_cast<double>(step - step0_) / wall : 0.0;
  r["collision_time"] = exact_.overdamped ? json(nullptr) : json(exact_.t_coll);
  r["steps_per_collision"] = exact_.t_coll / sc_.dt;
  r["restitution"] = {{"normal", exact_.normal},
                      {"tangential", exact_.tangential},
                      {"effective", exact_.effective},
                      {"normal_measured", measured_.normal},
                      {"tangential_measured", measured_.tangential},
                      {"effective_measured", measured_.effective},
                      {"normal_measured_min", measured_.normal_min},
                      {"normal_measured_max", measured_.normal_max},
                      {"overdamped", exact_.overdamped},
                      {"clamped", exact_.clamped}};
  r["error_estimate"] = {{"restitution_error", measured_.normal - exact_.normal},
                         {"effective_restitution_error", measured_.effective - exact_.effective},
                         {"max_overlap_over_R", mo_all / sc_.R},
                         {"dt", sc_.dt},
                         {"stability_limit_dt", stability_limit_dt(exact_.omega0, exact_.b)}};
  r["energy"] = {{"initial", std::isfinite(E_initial_) ? json(E_initial_) : json(nullptr)},
                 {"final", std::isfinite(E_last_) ? json(E_last_) : json(nullptr)},
                 {"elastic_initial", std::isfinite(Eel_initial_) ? json(Eel_initial_) : json(nullptr)},
                 {"elastic_final", std::isfinite(Eel_last_) ? json(Eel_last_) : json(nullptr)}};
  // kinetic + elastic: conserved by an elastic gas, so its drift is the integrator's energy error over the run
  if (E_initial_ + Eel_initial_ > 0)
    r["energy"]["total_relative_drift"] = (E_last_ + Eel_last_) / (E_initial_ + Eel_initial_) - 1.0;
  // cooling fit over the window (default: after five initial mean free times, when the lattice has melted)
  // the start temperature: the lattice's sigma, or a state file's measured one (E = d N T / 2 at t = 0)
  const double T0 = !sc_.initial_from.empty() && E_initial_ > 0
                        ? 2.0 * E_initial_ / (sc_.dim * static_cast<double>(sc_.particles))
                        : sc_.mass * sc_.sigma;
  const double omega = collision_frequency(sc_, T0);
  const double t_lo = sc_.fit_start >= 0 ? sc_.fit_start : 5.0 / omega;
  const double t_hi = sc_.fit_end > 0 ? sc_.fit_end : sc_.t_end;
  const CoolingFit fit = fit_cooling(series_t_, series_E_, t_lo, t_hi);
  json fj = {{"beta", nullptr}, {"beta_stderr", nullptr}, {"t_c", nullptr}, {"t_c_stderr", nullptr},
             {"window", {t_lo, t_hi}}, {"points", fit.points}};
  if (fit.ok) {
    fj["beta"] = fit.beta;
    fj["beta_stderr"] = fit.beta_stderr;
    fj["t_c"] = fit.t_c;
    fj["t_c_stderr"] = fit.t_c_stderr;
    fj["E_s"] = fit.E_s;
    fj["window"] = {fit.t_lo, fit.t_hi};
    // Enskog/Haff prediction from the temperature at the window start
    const double Ts = 2.0 * fit.E_s / (sc_.dim * static_cast<double>(sc_.particles));
    fj["t_c_haff"] = haff_t0(sc_, Ts);  // t0 of T = T_s / (1 + t/t0)^2: the t_c a beta = 2 fit should find
    const CoolingFit f2 = fit_cooling(series_t_, series_E_, t_lo, t_hi, 2.0);
    if (f2.ok) {
      fj["t_c_beta2"] = f2.t_c;
      fj["t_c_beta2_stderr"] = f2.t_c_stderr;
      fj["t_c_haff_beta2"] = haff_t0(sc_, 2.0 * f2.E_s / (sc_.dim * static_cast<double>(sc_.particles)));
    }
  }
  // the paper's beta is the late-stage exponent of its Eq. (1): beside the free-window fit, the log-log slope of E
  // over the last decade of the run (-> beta only once t >> t_c), and Eq. (1) fitted from t = 0 with E(0) held
  auto opt = [](double x) { return std::isfinite(x) ? json(x) : json(nullptr); };
  {
    const double te = t_hi;
    const PowerFit ld = fit_power_law(series_t_, series_E_, te / 10.0, te);
    fj["last_decade"] = {{"beta", opt(-ld.exponent)}, {"beta_stderr", opt(ld.exponent_stderr)},
                         {"window", {opt(ld.t_lo), opt(ld.t_hi)}}, {"points", ld.points}};
    json e1 = {{"beta", nullptr}, {"beta_stderr", nullptr}, {"t_c", nullptr}, {"t_c_stderr", nullptr},
               {"E0", nullptr}, {"window", {0.0, te}}, {"points", 0}};
    if (!series_t_.empty() && series_t_.front() == 0.0 && series_E_.front() > 0) {
      const CoolingFit f0 = fit_cooling(series_t_, series_E_, 0.0, te, NAN, series_E_.front());
      e1["points"] = f0.points;
      e1["E0"] = series_E_.front();
      if (f0.ok) {
        e1["beta"] = f0.beta;
        e1["beta_stderr"] = f0.beta_stderr;
        e1["t_c"] = f0.t_c;
        e1["t_c_stderr"] = f0.t_c_stderr;
        e1["window"] = {f0.t_lo, f0.t_hi};
      }
    }
    fj["eq1_from_zero"] = e1;
  }
  r["fit"] = fj;
  // growth laws of the paper's measurements, each over its own window: from analysis.growth_start, or (default)
  // from the first analysis time after the quantity was last at its noise floor, to the energy fit's end
  json growth = json::object();
  if (analyzer_ && !analysis_rows_.empty()) {
    const std::size_t off = series_t_.size() - analysis_rows_.size();
    auto col = [&](const std::string& name) {
      std::vector<double> ys;
      for (std::size_t q = 0; q < analysis_columns_.size(); ++q)
        if (analysis_columns_[q] == name)
          for (const auto& row : analysis_rows_) ys.push_back(row[q]);
      return ys;
    };
    std::vector<double> ts(series_t_.begin() + static_cast<std::ptrdiff_t>(off), series_t_.end());
    // the first time after the last sample at which above(i) fails (ts.front() if it never fails)
    auto left_floor = [&](auto above) {
      double start = ts.front();
      for (std::size_t i = 0; i < ts.size(); ++i)
        if (!above(i)) start = i + 1 < ts.size() ? ts[i + 1] : INFINITY;
      return start;
    };
    auto fit_growth = [&](const std::vector<double>& ys, double start, const char* rule, double sign) {
      const double lo = sc_.growth_start >= 0 ? sc_.growth_start : start;
      const PowerFit pf = fit_power_law(ts, ys, lo, t_hi);
      return json{{"exponent", opt(sign * pf.exponent)},
                  {"exponent_stderr", opt(pf.exponent_stderr)},
                  {"window", {opt(std::isfinite(pf.t_lo) ? pf.t_lo : lo), t_hi}},
                  {"window_rule", sc_.growth_start >= 0 ? "analysis.growth_start" : rule},
                  {"points", pf.points}};
    };
    const std::vector<double> d2 = col("drho2"), d2x = col("drho2_excess"), lam = col("lambda"), ek = col("E_k");
    double d2start = ts.front();
    if (d2.size() == ts.size() && d2x.size() == ts.size()) {
      // the shot noise 1/n_bar is drho2 - drho2_excess; the clustered part dominates once the excess exceeds it
      d2start = left_floor([&](std::size_t i) { return d2x[i] > d2[i] - d2x[i]; });
      const char* rule = "drho2_excess > shot noise 1/n_bar";
      growth["drho2"] = fit_growth(d2, d2start, rule, 1.0);
      growth["drho2"]["shot_noise"] = d2[0] - d2x[0];
      growth["drho2_excess"] = fit_growth(d2x, d2start, rule, 1.0);
    }
    if (lam.size() == ts.size()) {
      // a noise-dominated field has the flat spectrum's lambda, set by the grid: start with drho2's window
      growth["lambda"] = fit_growth(lam, d2start, "with drho2 (the spectrum is shot noise before)", 1.0);
      growth["lambda"]["units"] = "L (lambda L = L / <K>, the wavelength of the mean wavenumber; complete shells K <= g/2)";
    }
    if (ek.size() == ts.size() && series_E_[off] > 0) {
      // E_k of uncorrelated velocities is about E / n_bar (one thermal energy per cell): the t = 0 ratio E_k/E is
      // the floor, left once the mean flow holds twice that share
      const double floor = ek[0] / series_E_[off];
      const double start = left_floor([&](std::size_t i) { return ek[i] > 2.0 * floor * series_E_[off + i]; });
      json j = fit_growth(ek, start, "E_k / E > 2 (E_k / E)(t = 0)", 1.0);
      // Eq. (2): E_k ~ t^(-D/2)
      j["D"] = j["exponent"].is_null() ? json(nullptr) : json(-2.0 * j["exponent"].get<double>());
      j["D_stderr"] = j["exponent_stderr"].is_null() ? json(nullptr) : json(2.0 * j["exponent_stderr"].get<double>());
      growth["E_k"] = j;
    }
  }
  r["growth"] = growth;
  // box counting of the last analysis time, per threshold, on the fractal grid
  json fr = nullptr;
  if (analyzer_ && analyzer_->last() && sc_.fractal) {
    const Frame& lf = *analyzer_->last();
    fr = {{"t", lf.t}, {"grid", lf.df_grid}, {"per_threshold", json::array()}};
    for (std::size_t i = 0; i < lf.df.size() && i < sc_.fractal_thresholds.size(); ++i)
      fr["per_threshold"].push_back({{"threshold", sc_.fractal_thresholds[i]},
                                     {"box_sizes", lf.df_box_sizes},
                                     {"counts", lf.df_counts[i]},
                                     {"d_f", opt(lf.df[i])},
                                     {"d_f_err", opt(lf.df_err[i])},
                                     {"fit_range", {opt(lf.df_eps_lo[i]), opt(lf.df_eps_hi[i])}}});
  }
  r["fractal"] = fr;
  r["haff"] = {{"t0_initial", haff_t0(sc_, T0)}, {"collision_frequency_initial", omega}, {"eps", eps_loss(sc_)},
               {"restitution_model", exact_.clamped ? "clamped" : "unclamped"}};
  r["timers"] = timers;
  r["rebuilds"] = rebuilds_;
  // awake particles (those that may touch something, see kWakeBuckets) over owned ones, averaged over the steps:
  // the share of the particles that get per-step work
  const double active_fraction = act_all[1] > 0 ? act_all[0] / act_all[1] : 0.0;
  r["active_fraction"] = active_fraction;
  r["tasks"] = tasks;
  r["balance"] = {{"rebalances", rebalances_},
                  {"by", sc_.balance_by_time ? "time" : sc_.balance_by_work ? "work" : "particles"},
                  {"layer_start", slab_.layer_start()},
                  {"load_max_over_avg_first", imbalance_first_ < 0 ? json(nullptr) : json(imbalance_first_)},
                  {"load_max_over_avg_last", imbalance_last_}};
  r["particles_per_rank"] = {{"min", nmin}, {"avg", static_cast<double>(nsum) / size_}, {"max", nmax}};
  r["memory"] = {{"peak_rss_max_bytes", rss_max}, {"peak_rss_total_bytes", rss_sum},
                 {"bytes_per_particle", rss_sum / static_cast<double>(sc_.particles)}};
  r["comm"] = {{"ghost_messages", cnt_all[0]}, {"ghost_bytes", cnt_all[1]}, {"migrated", cnt_all[2]},
               {"migrate_bytes", cnt_all[3]}};
  r["last_checkpoint"] = last_checkpoint_.empty() ? json(nullptr) : json(last_checkpoint_);
  r["restart"] = restart_note_.empty() ? json(nullptr) : json(restart_note_);
  r["state_hash"] = hash;
  write_json_atomic(out_ + "/report.json", r);

  if (opt_.quiet) return;
  progress(step, true);
  std::fprintf(stderr, "\n%-10s %10s %10s %10s %8s\n", "phase", "min (s)", "avg (s)", "max (s)", "%total");
  double tot = 0;
  for (int q = 0; q < kPhases; ++q) tot += timers[phase_name(q)]["avg"].get<double>();
  for (int q = 0; q < kPhases; ++q) {
    const auto& t = timers[phase_name(q)];
    std::fprintf(stderr, "%-10s %10.3f %10.3f %10.3f %7.1f%%\n", phase_name(q), t["min"].get<double>(),
                 t["avg"].get<double>(), t["max"].get<double>(), tot > 0 ? 100.0 * t["avg"].get<double>() / tot : 0.0);
  }
  std::fprintf(stderr,
               "ghost refresh overlapped with interior forces: %.3f s (avg over ranks); exposed comm wait is in 'comm'\n"
               "particles per rank: min %ld avg %.1f max %ld; neighbour rebuilds: %lld; awake: %.1f%%\n"
               "%lld particles, %lld steps in %.2f s: %.4g particle-steps/s on %d rank(s) x %d thread(s)\n",
               timers["comm_hidden"]["avg"].get<double>(), nmin, static_cast<double>(nsum) / size_, nmax,
               static_cast<long long>(rebuilds_), 100.0 * active_fraction, static_cast<long long>(sc_.particles),
               static_cast<long long>(step - step0_), wall, r["particle_steps_per_second"].get<double>(), size_, threads_);
  {
    // the task line: tasks run, per-thread busy seconds of the slowest and fastest thread of all ranks over the
    // step graphs' wall time, and how often a block's force task stayed on its thread
    double bmin = INFINITY, bmax = 0;
    for (const auto& rk : tasks["per_thread_busy_seconds"])
      for (const auto& b : rk) bmin = std::min(bmin, b.get<double>()), bmax = std::max(bmax, b.get<double>());
    const double g = tasks["graph_seconds_max"].get<double>();
    std::fprintf(stderr,
                 "tasks: %llu run in %llu step graphs (%.3f s), %d blocks of ~%lld particles; busy per thread %.3f-%.3f "
                 "s (%.0f-%.0f%% of the graphs); same thread as the step before: %s\n",
                 static_cast<unsigned long long>(tasks["executed"].get<std::uint64_t>()),
                 static_cast<unsigned long long>(tasks["graph_steps"].get<std::uint64_t>()), g, blocks(),
                 static_cast<long long>(sc_.task_block), bmin, bmax, g > 0 ? 100 * bmin / g : 0.0,
                 g > 0 ? 100 * bmax / g : 0.0,
                 tasks["same_thread_fraction"].is_null()
                     ? "-"
                     : fmt::format("{:.1f}%", 100 * tasks["same_thread_fraction"].get<double>()).c_str());
  }
  if (fit.ok)
    std::fprintf(stderr, "energy fit over t in [%.3g, %.3g]: beta = %.3f +- %.3f, t_c = %.4g +- %.2g\n", fit.t_lo,
                 fit.t_hi, fit.beta, fit.beta_stderr, fit.t_c, fit.t_c_stderr);
  std::fprintf(stderr, "restitution r_n: exact %.4f, measured %.4f (error %.2g at dt = %g); max overlap %.3g R\n",
               exact_.normal, measured_.normal, measured_.normal - exact_.normal, sc_.dt, mo_all / sc_.R);
  std::fprintf(stderr, "report: %s/report.json  series: %s/series.csv  state_hash %s  (stopped by %s)\n", out_.c_str(),
               out_.c_str(), hash.c_str(), stop_reason.c_str());
}

int Engine::run() {
  out_ = opt_.out_dir.empty() ? sc_.out_dir : opt_.out_dir;
  {
    std::unique_ptr<Error> e;
    if (rank_ == 0) {
      std::error_code ec;
      std::filesystem::create_directories(out_ + "/checkpoints", ec);
      if (ec) e = std::make_unique<IOError>(out_ + ": cannot create the output folder: " + ec.message());
    }
    comm::agree(comm_, e.get());
  }
  placement_ = comm::check_placement(comm_, threads_);
  if (const std::string w = comm::placement_warning(placement_); rank_ == 0 && !opt_.quiet && !w.empty())
    std::fprintf(stderr, "%s\n", w.c_str());
  exact_ = sc_.exact();
  const double limit = stability_limit_dt(exact_.omega0, exact_.b);
  if (sc_.dt >= limit)
    throw InputError(fmt::format(
        "{}: run.dt = {:g} is beyond the integrator's stability limit {:.4g} for contact.stiffness = {:g}, gamma = {:g} "
        "({} convention); use run.dt <= {:.3g}",
        sc_.source, sc_.dt, limit, sc_.Y, sc_.gamma, sc_.convention, std::min(exact_.t_coll / 25.0, 0.5 * limit)));
  if (rank_ == 0 && !opt_.quiet) {
    if (exact_.overdamped && !exact_.clamped)
      std::fprintf(stderr, "warning: gamma = %g is at or past the critical damping %g: contacts do not rebound (r_n = 0)\n",
                   sc_.gamma, exact_.critical_gamma);
    else if (exact_.t_coll / sc_.dt < 10.0)
      std::fprintf(stderr, "warning: only %.1f steps per collision (run.dt = %g, t_coll = %.4g): restitution error is large\n",
                   exact_.t_coll / sc_.dt, sc_.dt, exact_.t_coll);
  }
  measured_ = measure_restitution(law_, sc_.dim, sc_.dt, sc_.restitution_phases, 4);
  if (stopped_before_start(comm_, "the restitution calibration")) return kExitOk;

  std::vector<std::vector<double>> keep_rows;
  if (!opt_.restart.empty()) {
    restarted_ = true;
  } else if (!sc_.initial_from.empty()) {
    init_from_file();
  } else {
    init_lattice();
  }
  if (sc_.analysis) {
    AnalysisConfig ac;
    ac.dim = sc_.dim;
    ac.L = sc_.L;
    ac.mass = sc_.mass;
    ac.particles = sc_.particles;
    ac.grid = sc_.grid;
    ac.cic = sc_.cic;
    ac.pdf = sc_.pdf;
    ac.pdf_bins = sc_.pdf_bins;
    ac.spectrum = sc_.spectrum;
    ac.fractal = sc_.fractal;
    ac.fractal_grid = sc_.fractal_grid;
    ac.fractal_thresholds = sc_.fractal_thresholds;
    ac.fields = sc_.fields;
    ac.fields_path = sc_.fields ? out_ + "/fields.h5" : std::string();
    ac.fields_append = restarted_;
    analyzer_ = std::make_unique<Analyzer>(comm_, ac);
    analysis_columns_ = analyzer_->columns();
  }
  columns_ = {"t", "E"};
  std::size_t q = 0;
  for (; q < analysis_columns_.size() && q < 2; ++q) columns_.push_back(analysis_columns_[q]);
  columns_.push_back("contacts");
  columns_.push_back("max_overlap");
  columns_.push_back("E_el");
  for (; q < analysis_columns_.size(); ++q) columns_.push_back(analysis_columns_[q]);
  columns_.push_back("step");
  if (restarted_ && rank_ == 0) {
    // continue the series of the earlier links of a chain: keep its rows up to the restart step
    std::vector<std::string> cols;
    std::vector<std::vector<double>> rows;
    if (read_series(out_ + "/series.csv", cols, rows) && cols == columns_)
      for (auto& r : rows)
        if (r.back() <= static_cast<double>(step0_)) keep_rows.push_back(r);
  }
  for (const auto& r : keep_rows) {
    series_t_.push_back(r[0]);
    series_E_.push_back(r[1]);
    if (std::isnan(E_initial_)) E_initial_ = r[1];
    const auto el = std::find(columns_.begin(), columns_.end(), "E_el") - columns_.begin();
    if (std::isnan(Eel_initial_)) Eel_initial_ = r[static_cast<std::size_t>(el)];
  }
  if (rank_ == 0) series_.open(out_ + "/series.csv", columns_, keep_rows);
  rebuild(step0_, restarted_);
  samples_ = sample_steps(sc_);
  next_sample_ = 0;
  while (next_sample_ < samples_.size() && samples_[next_sample_] <= step0_ && restarted_) ++next_sample_;
  wall0_ = MPI_Wtime();
  last_ckpt_wall_ = wall0_;
  last_progress_ = wall0_;
  int rc = 0;
  auto go = [&](auto dimc) {
    constexpr int D = decltype(dimc)::value;
    with_contact_flags(law_.flags(), [&](auto fc) { rc = loop<D, decltype(fc)::value>(); });
  };
  sc_.dim == 2 ? go(std::integral_constant<int, 2>{}) : go(std::integral_constant<int, 3>{});
  return rc;

}

// Physics fields compared on restart.
std::vector<std::pair<std::string, std::string>> physics_diff(const Scene& a, const Scene& b) {
  std::vector<std::pair<std::string, std::string>> d;
  auto cmp = [&](const char* key, double x, double y) {
    if (x != y) d.emplace_back(key, fmt::format("{:g} -> {:g}", x, y));
  };
  cmp("system.dimension", a.dim, b.dim);
  cmp("system.particles", static_cast<double>(a.particles), static_cast<double>(b.particles));
  cmp("system.box", a.L, b.L);
  cmp("system.radius", a.R, b.R);
  cmp("system.mass", a.mass, b.mass);
  cmp("contact.stiffness", a.Y, b.Y);
  cmp("contact.normal_damping", a.gamma, b.gamma);
  cmp("contact.tangential_damping", a.gamma_s, b.gamma_s);
  cmp("contact.clamp", a.clamp, b.clamp);
  cmp("run.dt", a.dt, b.dt);
  cmp("contact.damping (trapezoidal)", a.trapezoidal, b.trapezoidal);
  if (a.convention != b.convention) d.emplace_back("contact.convention", a.convention + " -> " + b.convention);
  return d;
}

}  // namespace

void install_stop_handlers() {
  std::signal(SIGTERM, on_signal);
  std::signal(SIGUSR1, on_signal);
}

int run_simulation(MPI_Comm comm, const RunOptions& opt) {
  install_stop_handlers();  // main installs them before parsing; again here for embedders and the tests
  struct ClearSignal {      // a signal ends this run only (the tests run several in one process)
    ~ClearSignal() { g_signal = 0; }
  } clear_signal;
  int rank = 0;
  MPI_Comm_rank(comm, &rank);
  if (opt.restart.empty()) {
    Scene sc = load_scene(opt.scene_file, opt.sets);
    if (stopped_before_start(comm, "the scene's parse")) return kExitOk;
    const std::string out = opt.out_dir.empty() ? sc.out_dir : opt.out_dir;
    if (out.empty()) throw InputError(sc.source + ": output.dir is empty: give an output folder with --out DIR");
    admit_memory(comm, sc);
    FolderClaim claim;
    claim.dir = out;
    claim.overwrite = opt.overwrite;
    const OutputLock lock = claim_output_folder(comm, claim);
    Engine e(comm, sc, opt);
    return e.run();
  }
  // restart: the scene is the checkpoint's own, with the --set overrides
  if (!opt.scene_file.empty())
    throw InputError("--restart " + opt.restart + ": the scene comes from the checkpoint, so " + opt.scene_file +
                     " would not be read; give changes as --set SECTION.KEY=VALUE");
  std::string path = opt.restart;
  Particles p;
  CheckpointMeta meta;
  std::vector<std::string> bad;
  if (std::filesystem::is_directory(path)) {
    // a folder: its newest checkpoint that passes every check; a newer one that fails is named and skipped
    auto all = list_checkpoints(path);
    if (all.empty()) all = list_checkpoints(path + "/checkpoints");
    if (all.empty()) throw InputError("--restart " + path + ": no checkpoint_<step>.h5 in this folder");
    std::string first_problem;
    path.clear();
    for (auto it = all.rbegin(); it != all.rend() && path.empty(); ++it) {
      try {
        meta = read_checkpoint(comm, it->second, p);
        path = it->second;
      } catch (const Error& e) {
        if (e.code != kExitInput) throw;
        if (first_problem.empty()) first_problem = e.what();
        bad.push_back(it->second);
        if (rank == 0) std::fprintf(stderr, "warning: %s; skipped, trying the next older checkpoint\n", e.what());
      }
    }
    if (path.empty())
      throw InputError("--restart " + opt.restart + ": no checkpoint here passes its checks (newest: " +
                       first_problem + ")");
    if (!bad.empty() && rank == 0)
      std::fprintf(stderr, "warning: restarting from %s, the newest valid checkpoint\n", path.c_str());
  } else {
    meta = read_checkpoint(comm, path, p);
  }
  if (stopped_before_start(comm, "the checkpoint's read")) return kExitOk;
  for (const auto& set : opt.sets) {  // before the scene resolves them (a new N would first clash with the box)
    const std::string key = set.substr(0, set.find('='));
    if (key == "system.particles" || key == "system.dimension")
      throw InputError(fmt::format("--restart {}: {} comes from the checkpoint ({} particles in {}D) and cannot "
                                   "change on restart; drop --set {}",
                                   path, key, meta.particles, meta.dim, set.size() > 60 ? key : set));
  }
  Scene old = load_scene_text(meta.scene_toml, path, {});
  Scene sc = load_scene_text(meta.scene_toml, path, opt.sets);
  if (meta.particles != sc.particles || meta.dim != sc.dim)
    throw InputError(fmt::format("--restart {}: the checkpoint holds {} particles in {}D, its scene {} in {}D",
                                 path, meta.particles, meta.dim, sc.particles, sc.dim));
  const auto diff = physics_diff(old, sc);
  std::string note = "restarted from " + path + " at step " + std::to_string(meta.step);
  if (!diff.empty()) {
    std::string what;
    for (const auto& [k, v] : diff) what += (what.empty() ? "" : ", ") + k + " " + v;
    if (!opt.allow_physics_change)
      throw InputError("--restart " + path + ": the --set options change the physics (" + what +
                       "); add --allow-physics-change to do it anyway");
    note += "; physics changed on restart: " + what;
  }
  if (meta.step >= sc.steps)
    throw InputError(fmt::format("--restart {}: the checkpoint is at t = {:g}, already at or past run.t_end = {:g}; "
                                 "extend it with --set run.t_end=...",
                                 path, meta.time, sc.t_end));
  // without --out a restart continues in the folder of the run it continues (DIR of DIR/checkpoints/...), so that
  // `--restart DIR` alone extends that run; a checkpoint from elsewhere goes to the scene's output.dir
  const std::filesystem::path from_dir = std::filesystem::path(path).parent_path();
  std::string out = opt.out_dir;
  if (out.empty() && from_dir.filename() == "checkpoints")
    out = from_dir.parent_path().empty() ? std::string(".") : from_dir.parent_path().string();
  if (out.empty()) out = sc.out_dir;
  if (out.empty()) throw InputError(path + ": output.dir is empty: give an output folder with --out DIR");
  FolderClaim claim;
  claim.dir = out;
  claim.overwrite = opt.overwrite;
  claim.restart_from = path;
  claim.restart_step = meta.step;
  claim.ignore = bad;
  admit_memory(comm, sc);
  const OutputLock lock = claim_output_folder(comm, claim);
  RunOptions in_folder = opt;
  in_folder.out_dir = out;
  Engine e(comm, sc, in_folder);
  e.p_ = std::move(p);
  e.p_.dim = sc.dim;
  e.step0_ = meta.step;
  e.rebuilds_ = meta.rebuilds;
  e.restart_note_ = note;
  return e.run();
}

std::string scene_info_json(const Scene& sc, int ranks, int threads, bool measure) {
  json j;
  const ExactRestitution ex = sc.exact();
  j["source"] = sc.source;
  j["dimension"] = sc.dim;
  j["particles"] = sc.particles;
  j["box"] = sc.L;
  j["volume_fraction"] = sc.alpha;
  j["convention"] = sc.convention;
  j["damping_scheme"] = sc.trapezoidal ? "trapezoidal" : "half_step";
  j["stiffness"] = sc.Y;
  j["normal_damping"] = sc.gamma;
  j["tangential_damping"] = sc.gamma_s;
  j["restitution"] = {{"normal", ex.normal}, {"tangential", ex.tangential}, {"effective", ex.effective},
                      {"overdamped", ex.overdamped}, {"critical_normal_damping", ex.critical_gamma}};
  if (measure) {
    const MeasuredRestitution m = measure_restitution(sc.law(), sc.dim, sc.dt, sc.restitution_phases, 4);
    j["restitution"]["normal_measured"] = m.normal;
    j["restitution"]["tangential_measured"] = m.tangential;
    j["restitution"]["effective_measured"] = m.effective;
    j["restitution"]["normal_measured_spread"] = {m.normal_min, m.normal_max};
  }
  j["collision_time"] = ex.overdamped ? json(nullptr) : json(ex.t_coll);
  j["steps_per_collision"] = ex.t_coll / sc.dt;
  j["dt"] = sc.dt;
  j["stability_limit_dt"] = stability_limit_dt(ex.omega0, ex.b);
  j["t_end"] = sc.t_end;
  j["steps"] = sc.steps;
  const double T0 = sc.mass * sc.sigma;
  j["collision_frequency_initial"] = collision_frequency(sc, T0);
  j["mean_free_time_initial"] = 1.0 / collision_frequency(sc, T0);
  j["haff_t0_initial"] = haff_t0(sc, T0);
  const double cutoff = 2.0 * sc.R + sc.skin;
  const int layers = static_cast<int>(std::floor(sc.L / cutoff));
  j["slab_layers"] = layers;
  j["max_ranks"] = layers;
  const MemoryEstimate mem = memory_estimate(sc, ranks);
  j["memory_estimate_bytes"] = mem.total_bytes;
  j["memory_estimate_bytes_per_particle"] = mem.bytes_per_particle;
  // run time from the throughput measured on this project's 2-core machine (bench/RESULTS.md)
  // (bench/RESULTS.md 2026-12-13: 8e7 on one core for the first 2000 steps of the default scene; 5e7 allows for
  // analysis, output and denser late-time states)
  constexpr double kParticleStepsPerCoreSecond = 5e7;
  const double est = static_cast<double>(sc.particles) * static_cast<double>(sc.steps) /
                     (kParticleStepsPerCoreSecond * ranks * threads);
  j["estimated_run_seconds"] = est;
  j["ranks"] = ranks;
  j["threads"] = threads;
  return j.dump(2);
}

}  // namespace granular
