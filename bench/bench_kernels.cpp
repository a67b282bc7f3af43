// Google Benchmark kernels of one rank: cell sort, neighbour build, contact force (each compile-time
// specialization against a run-time "general" kernel), integration, ghost refresh, density binning, spectrum,
// checkpoint write, a STREAM-like bandwidth kernel, and a whole step compared with its memory-bandwidth
// floor. bench_tasks.cpp adds OpenMP tasks over blocks of particles (register_task_benchmarks).
//
// Every state is built the way the engine builds it (app/initial.cpp, app/rebuild.cpp): the embedded default scene
// (load_scene, so the volume fraction is the default alpha = 0.074) with --set style overrides, velocities from the
// counter-based RNG (positions: see init_gas), then migrate, cell sort, ghosts, cell index and id-sorted neighbour
// lists through the same granular_core functions. One rank (MPI_COMM_SELF): the slab's neighbours are the rank itself,
// which is the engine's own 1-rank path, so the ghost refresh moves real bytes through MPI.
//
// Timing is wall clock (UseRealTime): the kernels run OpenMP threads (OMP_NUM_THREADS), whose work the main
// thread's CPU time would not show. Rates are Counter::kIsRate, so they divide by that wall time.
//
// --granular_size=small (the ctest smoke test) shrinks every size so that all benchmarks run in seconds.
#include <benchmark/benchmark.h>
#include <mpi.h>
#include <omp.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <map>
#include <memory>
#include <numeric>
#include <string>
#include <vector>

#include "app/scene.hpp"
#include "bench/bench_common.hpp"
#include "comm/fft_grid.hpp"
#include "comm/slab.hpp"
#include "io/checkpoint.hpp"
#include "kernels/cells.hpp"
#include "kernels/contact.hpp"
#include "kernels/density.hpp"
#include "kernels/force.hpp"
#include "kernels/integrate.hpp"
#include "kernels/rng.hpp"
#include "kernels/task_loop.hpp"

namespace granular::bench {
namespace {

bool g_small = false;  // --granular_size=small

// ------------------------------------------------------------------------------------------------------------
// One rank's state, built as the engine builds it.
struct State {
  Scene sc;
  ContactLaw law;
  std::unique_ptr<comm::Slab> slab;
  Particles p;
  NeighborLists nl;
  std::vector<std::uint32_t> order;
  std::vector<double> scratch;
  bool with_v = true;

  // migrate, cell sort, ghosts, cell index, neighbour lists: Engine::rebuild() without its timers
  void rebuild() {
    slab->migrate(p);
    sort_owned_by_cell(p, slab->grid(), order, scratch);
    slab->build_ghosts(p, with_v);
    index_cells(p, slab->grid(), slab->n_left_ghosts(), nl);
    build_neighbor_lists(p, slab->grid(), rlist(), nl);
  }
  double rlist() const { return 2.0 * sc.R + sc.skin; }
  std::size_t pairs() const { return nl.offset[p.nlocal]; }  // neighbour-list entries (each pair twice)
};

// The initial state. Velocities as Engine::init_lattice draws them (same RNG streams, momentum removed);
// positions not on its lattice: at the default alpha = 0.074 the lattice spacing (3.84 R) exceeds the list
// cutoff 2R + skin = 2.6 R, so a t = 0 state has empty neighbour lists and every pair kernel would time empty
// loops. The gas the run produces after a few collision times is disordered, with about 1% of the particles
// in contact; random sequential addition gives that state without running thousands of steps: uniform
// positions from the counter-based RNG, rejected while closer than 2R (1 - 0.005) to an accepted one, so the
// few contacts there are have overlaps below 0.01 R (a run's typical overlap: impact speed / omega0 ~ 0.01 R)
// and the step stays stable.
void init_gas(State& s) {
  const Scene& sc = s.sc;
  const int d = sc.dim;
  const auto n = static_cast<std::size_t>(sc.particles);
  Particles& p = s.p;
  p.dim = d;
  p.reserve_total(n);
  p.nlocal = n;
  p.nghost = 0;
  const double L = sc.L, hL = 0.5 * L, dmin = 2.0 * sc.R * (1.0 - 0.005), dmin2 = dmin * dmin;
  const int m = std::max(3, static_cast<int>(L / (2.0 * sc.R)));  // hash cells of side >= 2R
  const double w = L / m;
  const std::size_t ncell = d == 3 ? static_cast<std::size_t>(m) * m * m : static_cast<std::size_t>(m) * m;
  std::vector<std::int64_t> head(ncell, -1), next(n, -1);
  auto cell_of = [&](double c) { return std::min(m - 1, static_cast<int>(c / w)); };
  const double sd = std::sqrt(sc.sigma);
  for (std::size_t q = 0; q < n; ++q) {
    const std::uint64_t id = q;
    CounterRng pos(sc.seed, id, 3), vel(sc.seed, id, 2);
    double x[3] = {0, 0, 0};
    int c[3] = {0, 0, 0};
    for (std::uint64_t attempt = 0;; ++attempt) {
      for (int k = 0; k < d; ++k) {
        x[k] = pos.uniform(3 * attempt + static_cast<std::uint64_t>(k)) * L;
        c[k] = cell_of(x[k]);
      }
      bool free = true;
      const int zr = d == 3 ? 1 : 0;
      for (int dx = -1; dx <= 1 && free; ++dx)
        for (int dy = -1; dy <= 1 && free; ++dy)
          for (int dz = -zr; dz <= zr && free; ++dz) {
            const int cx = (c[0] + dx + m) % m, cy = (c[1] + dy + m) % m,
                      cz = d == 3 ? (c[2] + dz + m) % m : 0;
            const std::size_t cell = (static_cast<std::size_t>(cx) * m + cy) * (d == 3 ? m : 1) + cz;
            for (std::int64_t j = head[cell]; j >= 0 && free; j = next[static_cast<std::size_t>(j)]) {
              double r2 = 0;
              for (int k = 0; k < d; ++k) {
                const double dd = min_image(x[k] - p.x[k][static_cast<std::size_t>(j)], L, hL);
                r2 += dd * dd;
              }
              free = r2 >= dmin2;
            }
          }
      if (free) break;
    }
    const std::size_t cell =
        (static_cast<std::size_t>(c[0]) * m + c[1]) * (d == 3 ? m : 1) + (d == 3 ? c[2] : 0);
    next[q] = head[cell];
    head[cell] = static_cast<std::int64_t>(q);
    for (int k = 0; k < d; ++k) {
      p.x[k][q] = x[k];
      p.v[k][q] = sd * vel.normal(k);
      p.a[k][q] = 0.0;
    }
    p.id[q] = id;
  }
  for (int k = 0; k < d; ++k) {
    double mean = 0;
    for (std::size_t q = 0; q < n; ++q) mean += p.v[k][q];
    mean /= static_cast<double>(n);
    for (std::size_t q = 0; q < n; ++q) p.v[k][q] -= mean;
  }
}

// What each contact benchmark switches on: the scene overrides and the flags the engine would dispatch on.
struct Variant {
  const char* name;
  int dim;
  std::vector<std::string> sets;
};
const std::vector<Variant>& variants() {
  static const std::vector<Variant> v = {
      {"3d_full", 3, {}},
      {"3d_normal", 3, {"contact.tangential_damping=0"}},
      {"3d_elastic", 3, {"contact.normal_damping=0", "contact.tangential_damping=0"}},
      {"2d_full", 2, {"system.dimension=2"}},
      {"3d_clamp", 3, {"contact.clamp=true"}},
  };
  return v;
}

std::unique_ptr<State> make_state(const Variant& var, std::int64_t n) {
  auto s = std::make_unique<State>();
  std::vector<std::string> sets = var.sets;
  sets.push_back("system.particles=" + std::to_string(n));
  s->sc = load_scene("", sets);
  s->law = s->sc.law();
  s->with_v = (s->law.flags() & (kNormalDamping | kTangentialDamping)) != 0;
  s->slab = std::make_unique<comm::Slab>(MPI_COMM_SELF, s->sc.dim, s->sc.L, s->rlist());
  init_gas(*s);
  s->rebuild();
  return s;
}

// Read-only states shared by the benchmarks that do not move particles (force, neighbour build, halo): built
// once per (variant, N) and kept, so repetitions and filters do not rebuild them.
State& shared_state(int variant, std::int64_t n) {
  static std::map<std::pair<int, std::int64_t>, std::unique_ptr<State>> cache;
  auto& slot = cache[{variant, n}];
  if (!slot) slot = make_state(variants()[static_cast<std::size_t>(variant)], n);
  return *slot;
}

void set_rates(benchmark::State& st, double particles_per_iter, double bytes_per_iter) {
  const double it = static_cast<double>(st.iterations());
  st.counters["particles/s"] = benchmark::Counter(particles_per_iter * it, benchmark::Counter::kIsRate);
  if (bytes_per_iter > 0)
    st.counters["bytes/s"] = benchmark::Counter(bytes_per_iter * it, benchmark::Counter::kIsRate);  // 1e9 = G
  st.counters["threads"] = omp_get_max_threads();
}

// ------------------------------------------------------------------------------------------------------------
// STREAM-like bandwidth. Byte convention of STREAM: copy moves 16 B per element, triad 24 B (each array
// element read or written counts once; write-allocate traffic is not counted). The floor of the step uses the
// same convention, so floor = bytes / bandwidth compares like with like. Arrays are first-touched by the same
// static OpenMP split that uses them. The default size (3 x 2^25 doubles = 768 MiB) is beyond the 512 MiB L3
// this VM reports.
struct StreamArrays {
  std::size_t n;
  std::unique_ptr<double[]> a, b, c;
  explicit StreamArrays(std::size_t n_) : n(n_), a(new double[n_]), b(new double[n_]), c(new double[n_]) {
    double *pa = a.get(), *pb = b.get(), *pc = c.get();
#pragma omp parallel for schedule(static)
    for (std::size_t i = 0; i < n; ++i) {
      pa[i] = 1.0;
      pb[i] = 2.0;
      pc[i] = 0.5;
    }
  }
  void triad(double s) {
    double* __restrict pa = a.get();
    const double* __restrict pb = b.get();
    const double* __restrict pc = c.get();
#pragma omp parallel for schedule(static)
    for (std::size_t i = 0; i < n; ++i) pa[i] = pb[i] + s * pc[i];
  }
  void copy() {
    double* __restrict pa = a.get();
    const double* __restrict pb = b.get();
#pragma omp parallel for schedule(static)
    for (std::size_t i = 0; i < n; ++i) pa[i] = pb[i];
  }
};
std::size_t stream_elements() { return g_small ? (std::size_t{1} << 20) : (std::size_t{1} << 25); }

// Best triad bandwidth seen in this process (B/s): BM_StreamTriad's passes and triad_bandwidth()'s own.
double g_best_triad = 0;

void BM_StreamTriad(benchmark::State& st) {
  StreamArrays s(static_cast<std::size_t>(st.range(0)));
  const double bytes = 24.0 * static_cast<double>(s.n);
  for (auto _ : st) {
    const auto t0 = Clock::now();
    s.triad(3.0);
    benchmark::ClobberMemory();
    g_best_triad = std::max(g_best_triad, bytes / seconds_since(t0));
  }
  set_rates(st, 0, bytes);
  st.counters["best_GBps"] = g_best_triad * 1e-9;
}
void BM_StreamCopy(benchmark::State& st) {
  StreamArrays s(static_cast<std::size_t>(st.range(0)));
  for (auto _ : st) {
    s.copy();
    benchmark::ClobberMemory();
  }
  set_rates(st, 0, 16.0 * static_cast<double>(s.n));
}

// The bandwidth the floor divides by: the best triad pass of this process, BM_StreamTriad's or (the first
// time a step benchmark asks, so that a filter without BM_StreamTriad still has one) 10 passes on arrays of
// the same size. Best-of, as STREAM reports, because noise only ever makes a pass slower; a higher bandwidth
// gives a shorter floor, so the step is never flattered by a slow bandwidth pass.
double triad_bandwidth() {
  static bool measured = false;
  if (!measured) {
    StreamArrays s(stream_elements());
    for (int r = 0; r < 10; ++r) {
      const auto t0 = Clock::now();
      s.triad(3.0);
      benchmark::ClobberMemory();
      g_best_triad = std::max(g_best_triad, 24.0 * static_cast<double>(s.n) / seconds_since(t0));
    }
    measured = true;
  }
  return g_best_triad;
}

// ------------------------------------------------------------------------------------------------------------
// Force: owner computes over blocks of particles, as Engine::forces() does over its cell blocks (here a plain
// dynamic loop: no refresh to overlap).
constexpr std::size_t kBlock = 1024;

template <class Kernel>
void all_blocks(const State& s, std::vector<ForceStats>& stats, Kernel&& kernel) {
  const std::size_t n = s.p.nlocal, nb = (n + kBlock - 1) / kBlock;
  stats.assign(nb, ForceStats{});
#pragma omp parallel for schedule(dynamic, 1)
  for (std::size_t c = 0; c < nb; ++c) kernel(c * kBlock, std::min(n, (c + 1) * kBlock), stats[c]);
}

// ---- BASELINE ONLY, not part of the engine
// ----------------------------------------------------------------- The "general" contact kernel: the same
// law as kernels/contact.hpp, with the dimension and every scene switch (normal damping, tangential damping,
// clamp) decided at run time, per pair. It is what one kernel for all scenes would look like; the benchmark
// compares each compile-time specialization compute_accel<D, F> against it on the same state. The arithmetic
// is in the same order, so the results are bitwise equal (checked).
inline double contact_accel_general(const ContactLaw& c, int dim, unsigned flags, const double* dx,
                                    const double* dv, double* acc) {
  double r2 = 0.0;
  for (int k = 0; k < dim; ++k) r2 += dx[k] * dx[k];
  if (!(r2 < c.two_r_sq)) return 0.0;
  const double r = std::sqrt(r2);
  const double inv = 1.0 / r;
  double n[3];
  for (int k = 0; k < dim; ++k) n[k] = dx[k] * inv;
  const double xi = c.two_r - r;
  double fn = c.k * xi;
  double vn = 0.0;
  if ((flags & (kNormalDamping | kTangentialDamping)) != 0)
    for (int k = 0; k < dim; ++k) vn += dv[k] * n[k];
  const bool trap = (flags & kTrapezoidal) != 0;
  if ((flags & kNormalDamping) != 0) fn -= trap ? c.g_n * ((vn + c.dt_k * xi) * c.inv_an) : c.g_n * vn;
  if ((flags & kClamp) != 0) fn = fn > 0.0 ? fn : 0.0;
  for (int k = 0; k < dim; ++k) {
    double ak = fn * n[k];
    if ((flags & kTangentialDamping) != 0)
      ak -= trap ? c.g_t * ((dv[k] - vn * n[k]) * c.inv_at) : c.g_t * (dv[k] - vn * n[k]);
    acc[k] += ak;
  }
  return xi;
}

inline void compute_accel_general(const Particles& p, const NeighborLists& nl, const ContactLaw& law,
                                  double L, std::size_t b, std::size_t e, double* const* a, ForceStats& st) {
  const int dim = p.dim;
  const double hL = 0.5 * L;
  const std::uint32_t* off = nl.offset.data();
  const std::uint32_t* idx = nl.index.data();
  std::uint64_t contacts = 0;
  double worst = st.max_overlap;
  for (std::size_t i = b; i < e; ++i) {
    double acc[3] = {0.0, 0.0, 0.0};
    for (std::uint32_t q = off[i]; q < off[i + 1]; ++q) {
      const std::uint32_t j = idx[q];
      const unsigned flags = law.flags();  // per pair: nothing is fixed at compile time
      double dx[3], dv[3];
      for (int k = 0; k < dim; ++k) {
        dx[k] = min_image(p.x[k][i] - p.x[k][j], L, hL);
        dv[k] = (flags & (kNormalDamping | kTangentialDamping)) != 0 ? p.v[k][i] - p.v[k][j] : 0.0;
      }
      const double xi = contact_accel_general(law, dim, flags, dx, dv, acc);
      if (xi > 0.0) {
        ++contacts;
        worst = xi > worst ? xi : worst;
      }
    }
    for (int k = 0; k < dim; ++k) a[k][i] = acc[k];
  }
  st.contacts += contacts;
  st.max_overlap = worst;
}
// ---- end of the baseline ----------------------------------------------------------------------------------

// Seconds per force evaluation of the general kernel on each variant, for the speedup counter of the
// specialized benchmark registered after it (absent when a filter skips the general one).
std::map<int, double> g_general_seconds;

// Bytes a force evaluation must touch per owned particle (same convention as STREAM): its list offset (4 B)
// and list entries (4 B each), its own x (and v when damped) once, its a written once; neighbours' x, v are
// assumed to come from cache (cell-sorted order makes neighbours near in memory).
double force_bytes_per_particle(const State& s, bool reads_v) {
  const double d = s.sc.dim, nn = static_cast<double>(s.pairs()) / static_cast<double>(s.p.nlocal);
  return 4.0 + 4.0 * nn + 8.0 * d * (reads_v ? 3.0 : 2.0);
}

void force_counters(benchmark::State& st, const State& s, const std::vector<ForceStats>& stats,
                    bool reads_v) {
  const double n = static_cast<double>(s.p.nlocal);
  set_rates(st, n, n * force_bytes_per_particle(s, reads_v));
  std::uint64_t contacts = 0;
  for (const auto& c : stats) contacts += c.contacts;
  st.counters["list_per_particle"] = static_cast<double>(s.pairs()) / n;
  st.counters["contacts_per_particle"] = static_cast<double>(contacts) / n;
  st.counters["pairs/s"] = benchmark::Counter(
      static_cast<double>(s.pairs()) * static_cast<double>(st.iterations()), benchmark::Counter::kIsRate);
}

void BM_ContactForceGeneral(benchmark::State& st, int variant) {
  State& s = shared_state(variant, st.range(0));
  double* a[3] = {s.p.a[0].data(), s.p.a[1].data(), s.p.a[2].data()};
  std::vector<ForceStats> stats;
  auto kernel = [&](std::size_t b, std::size_t e, ForceStats& fs) {
    compute_accel_general(s.p, s.nl, s.law, s.sc.L, b, e, a, fs);
  };
  all_blocks(s, stats, kernel);  // warm
  const auto t0 = Clock::now();
  for (auto _ : st) {
    all_blocks(s, stats, kernel);
    benchmark::ClobberMemory();
  }
  g_general_seconds[variant] = seconds_since(t0) / static_cast<double>(st.iterations());
  force_counters(st, s, stats, s.with_v);
}

template <int D, unsigned F>
void BM_ContactForce(benchmark::State& st, int variant) {
  State& s = shared_state(variant, st.range(0));
  if (s.sc.dim != D || s.law.flags() != F) {
    st.SkipWithError("variant does not match the kernel's compile-time dimension and flags");
    return;
  }
  // The specialization must give the general kernel's bits: the comparison is between equal computations.
  const std::size_t n = s.p.nlocal;
  std::array<std::vector<double>, 3> ag;
  for (int k = 0; k < D; ++k) ag[k].assign(n, 0.0);
  double* pg[3] = {ag[0].data(), ag[1].data(), ag[2].data()};
  double* a[3] = {s.p.a[0].data(), s.p.a[1].data(), s.p.a[2].data()};
  std::vector<ForceStats> stats;
  all_blocks(s, stats, [&](std::size_t b, std::size_t e, ForceStats& fs) {
    compute_accel_general(s.p, s.nl, s.law, s.sc.L, b, e, pg, fs);
  });
  auto kernel = [&](std::size_t b, std::size_t e, ForceStats& fs) {
    compute_accel<D, F>(s.p, s.nl, s.law, s.sc.L, b, e, a, fs);
  };
  all_blocks(s, stats, kernel);
  for (int k = 0; k < D; ++k)
    if (std::memcmp(ag[k].data(), s.p.a[k].data(), n * sizeof(double)) != 0) {
      st.SkipWithError("specialized and general contact kernels differ");
      return;
    }
  const auto t0 = Clock::now();
  for (auto _ : st) {
    all_blocks(s, stats, kernel);
    benchmark::ClobberMemory();
  }
  const double mine = seconds_since(t0) / static_cast<double>(st.iterations());
  force_counters(st, s, stats, (F & (kNormalDamping | kTangentialDamping)) != 0);
  if (auto it = g_general_seconds.find(variant); it != g_general_seconds.end())
    st.counters["speedup_vs_general"] = it->second / mine;
}

// ------------------------------------------------------------------------------------------------------------
void BM_CellSort(benchmark::State& st) {
  // The input a real rebuild sees: the sorted state after every particle has flown until the fastest one
  // moved half the skin (the rebuild trigger), so the order is nearly, not exactly, the cell order.
  auto s = make_state(variants()[0], st.range(0));
  Particles& p = s->p;
  const std::size_t n = p.nlocal;
  double vmax2 = 0;
  for (std::size_t i = 0; i < n; ++i) {
    double v2 = 0;
    for (int k = 0; k < 3; ++k) v2 += p.v[k][i] * p.v[k][i];
    vmax2 = std::max(vmax2, v2);
  }
  const double tau = 0.5 * s->sc.skin / std::sqrt(vmax2);
  for (int k = 0; k < 3; ++k)
    for (std::size_t i = 0; i < n; ++i) p.x[k][i] = wrap(p.x[k][i] + tau * p.v[k][i], s->sc.L);
  p.nghost = 0;
  const Particles saved = p;
  for (auto _ : st) {
    st.PauseTiming();
    for (int k = 0; k < 3; ++k) {
      std::copy_n(saved.x[k].begin(), n, p.x[k].begin());
      std::copy_n(saved.v[k].begin(), n, p.v[k].begin());
      std::copy_n(saved.a[k].begin(), n, p.a[k].begin());
    }
    std::copy_n(saved.id.begin(), n, p.id.begin());
    st.ResumeTiming();
    sort_owned_by_cell(p, s->slab->grid(), s->order, s->scratch);
    benchmark::ClobberMemory();
  }
  // sort keys and permutation of id, x, v, a: read and written once each (STREAM convention, keys not
  // counted)
  set_rates(st, static_cast<double>(n), static_cast<double>(n) * 2.0 * (8.0 + 9.0 * 8.0));
}

void BM_NeighborBuild(benchmark::State& st) {
  State& s = shared_state(0, st.range(0));
  for (auto _ : st) {
    index_cells(s.p, s.slab->grid(), s.slab->n_left_ghosts(), s.nl);
    build_neighbor_lists(s.p, s.slab->grid(), s.rlist(), s.nl);
    benchmark::ClobberMemory();
  }
  const double n = static_cast<double>(s.p.nlocal);
  set_rates(st, n, 0);
  st.counters["list_per_particle"] = static_cast<double>(s.pairs()) / n;
}

// Bytes per particle of the integrator (3D, STREAM convention): kick_drift reads x, v, a and writes x, v
// (5 x 3 doubles = 120 B); kick reads v, a and writes v (3 x 3 doubles = 72 B).
constexpr double kKickDriftBytes3 = 120.0, kKickBytes3 = 72.0;

template <int D>
void kick_drift_all(State& s, DriftStats& all) {
  double* x[3] = {s.p.x[0].data(), s.p.x[1].data(), s.p.x[2].data()};
  double* v[3] = {s.p.v[0].data(), s.p.v[1].data(), s.p.v[2].data()};
  const double* a[3] = {s.p.a[0].data(), s.p.a[1].data(), s.p.a[2].data()};
  const std::size_t n = s.p.nlocal;
  DriftStats out;
#pragma omp parallel
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    const DriftStats mine = kick_drift<D>(x, v, a, n * t / nt, n * (t + 1) / nt, s.sc.dt, s.sc.L);
#pragma omp critical
    {
      out.step2 = std::max(out.step2, mine.step2);
      out.finite = out.finite && mine.finite;
    }
  }
  all = out;
}

template <int D>
void kick_all(State& s) {
  double* v[3] = {s.p.v[0].data(), s.p.v[1].data(), s.p.v[2].data()};
  const double* a[3] = {s.p.a[0].data(), s.p.a[1].data(), s.p.a[2].data()};
  const std::size_t n = s.p.nlocal;
#pragma omp parallel
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    kick<D>(v, a, n * t / nt, n * (t + 1) / nt, s.sc.dt);
  }
}

void BM_Integrate(benchmark::State& st) {
  auto s = make_state(variants()[0], st.range(0));
  DriftStats ds;
  for (auto _ : st) {
    kick_drift_all<3>(*s, ds);
    kick_all<3>(*s);
    benchmark::DoNotOptimize(ds);
  }
  const double n = static_cast<double>(s->p.nlocal);
  set_rates(st, n, n * (kKickDriftBytes3 + kKickBytes3));
}

// Ghost refresh through comm::Slab on MPI_COMM_SELF: pack the two boundary layers (contiguous ranges after
// the cell sort), Isend/Irecv to this rank, unpack into the ghost slots: what every step between rebuilds
// does.
void BM_HaloPack(benchmark::State& st) {
  State& s = shared_state(0, st.range(0));
  const std::uint64_t b0 = s.slab->counters().ghost_bytes;
  for (auto _ : st) {
    s.slab->begin_update(s.p, s.with_v);
    s.slab->end_update(s.p);
    benchmark::ClobberMemory();
  }
  const double it = static_cast<double>(st.iterations());
  const double bytes = static_cast<double>(s.slab->counters().ghost_bytes - b0) / it;
  set_rates(st, static_cast<double>(s.p.nghost), bytes);
  st.counters["ghosts"] = static_cast<double>(s.p.nghost);
}

// Binning for the analysis: touched planes, zeroed partial planes, deposit of weight and weighted velocity
// (fields = 1 + d), on the default 32^3 grid. Arg 1: nearest grid point (0) or cloud-in-cell (1).
void BM_DensityBinning(benchmark::State& st) {
  State& s = shared_state(0, st.range(0));
  const bool cic = st.range(1) != 0;
  density::Grid grid;
  grid.dim = 3;
  grid.g = s.sc.grid;
  grid.L = s.sc.L;
  const int fields = 4;
  const double* x[3] = {s.p.x[0].data(), s.p.x[1].data(), s.p.x[2].data()};
  const double* v[3] = {s.p.v[0].data(), s.p.v[1].data(), s.p.v[2].data()};
  std::vector<int> planes, slot;
  std::vector<double> partial;
  const std::size_t n = s.p.nlocal;
  for (auto _ : st) {
    density::touched_planes(grid, cic, x[0], n, planes);
    slot.assign(static_cast<std::size_t>(grid.g), -1);
    for (std::size_t q = 0; q < planes.size(); ++q)
      slot[static_cast<std::size_t>(planes[q])] = static_cast<int>(q);
    partial.assign(planes.size() * grid.plane() * fields, 0.0);
    density::deposit(grid, cic, x, v, n, slot.data(), fields, partial.data());
    benchmark::DoNotOptimize(partial.data());
  }
  // reads x, v of each particle once (the grid is cache-resident)
  set_rates(st, static_cast<double>(n), static_cast<double>(n) * 6.0 * 8.0);
}

// The r2c power spectrum with shell sums through FftGrid on MPI_COMM_SELF (FFTW_ESTIMATE plan, built outside
// the timed loop). Arg: g, the grid side.
void BM_Spectrum(benchmark::State& st) {
  const int g = static_cast<int>(st.range(0));
  comm::FftGrid fft(MPI_COMM_SELF, 3, g, true);
  std::vector<double> field(fft.local_cells());
  CounterRng rng(1, 2, 3);
  for (std::size_t c = 0; c < field.size(); ++c) field[c] = rng.uniform(c) - 0.5;
  for (auto _ : st) {
    auto E = fft.spectrum(field.data());
    benchmark::DoNotOptimize(E.data());
  }
  const double cells = static_cast<double>(field.size()), it = static_cast<double>(st.iterations());
  st.counters["cells/s"] = benchmark::Counter(cells * it, benchmark::Counter::kIsRate);
  st.counters["threads"] = omp_get_max_threads();
}

// A checkpoint write (parallel HDF5 on one rank, atomic: temporary, fsync, rename, directory fsync) into a
// temporary folder. Arg: particles. Bytes: id (8) + x, v, a (9 doubles) per particle = 80 B in 3D.
void BM_CheckpointWrite(benchmark::State& st) {
  const auto n = static_cast<std::size_t>(st.range(0));
  Particles p;
  p.dim = 3;
  p.reserve_total(n);
  p.nlocal = n;
  for (std::size_t i = 0; i < n; ++i) {
    p.id[i] = i;
    for (int k = 0; k < 3; ++k) {
      p.x[k][i] = static_cast<double>(i) * 0.001 + k;
      p.v[k][i] = 0.5 - static_cast<double>(k);
      p.a[k][i] = 1e-3 * static_cast<double>(i % 97);
    }
  }
  const std::string dir =
      (std::filesystem::temp_directory_path() / ("granular_bench_ckpt_" + std::to_string(getpid()))).string();
  std::filesystem::remove_all(dir);
  CheckpointMeta m;
  m.dim = 3;
  m.box = 1e4;
  m.particles = static_cast<std::int64_t>(n);
  m.scene_toml = "# bench";
  m.seed = 1;
  for (auto _ : st) {
    ++m.step;
    const std::string path = write_checkpoint(MPI_COMM_SELF, dir, p, m, 1);
    benchmark::DoNotOptimize(path.data());
  }
  std::filesystem::remove_all(dir);
  set_rates(st, static_cast<double>(n), static_cast<double>(n) * 80.0);
}

// ------------------------------------------------------------------------------------------------------------
// The whole step between rebuilds, as Engine::loop() runs it: kick_drift (+ the skin check), ghost refresh
// and force, kick. When the skin check asks for a rebuild it is done with the timer paused (BM_CellSort and
// BM_NeighborBuild measure it), so the time is that of the steps between rebuilds.
//
// Floor model: the bytes a step must touch per owned particle, STREAM convention (each array element read or
// written once per phase; neighbours' x, v come from cache; write-allocate not counted), 3D:
//   kick_drift   read x, v, a, write x, v                             5 x 3 x 8 = 120 B
//   force        read offset (4 B), list (4 B per entry), x, v;
//                write a                                             4 + 4 nn + 3 x 3 x 8 = 76 + 4 nn B
//   ghosts       per ghost: pack (read x, v; write buffer), unpack
//                (read buffer; write x, v): 4 x 6 x 8 = 192 B, times ghosts / particle
//   kick         read v, a, write v                                  3 x 3 x 8 = 72 B
// floor time = N x bytes_per_particle / triad bandwidth (measured in this run). floor_ratio = time / floor;
// each phase's ratio says which phase is off the floor.
void BM_Step(benchmark::State& st) {
  auto s = make_state(variants()[0], st.range(0));
  constexpr unsigned F = kNormalDamping | kTangentialDamping | kTrapezoidal;  // the default scene's law
  if (s->law.flags() != F) {
    st.SkipWithError("the default scene is not fully damped");
    return;
  }
  const double bw = triad_bandwidth();
  double* a[3] = {s->p.a[0].data(), s->p.a[1].data(), s->p.a[2].data()};
  std::vector<ForceStats> stats;
  auto force = [&]() {
    a[0] = s->p.a[0].data();
    a[1] = s->p.a[1].data();
    a[2] = s->p.a[2].data();
    all_blocks(*s, stats, [&](std::size_t b, std::size_t e, ForceStats& fs) {
      compute_accel<3, F>(s->p, s->nl, s->law, s->sc.L, b, e, a, fs);
    });
  };
  force();  // a(0)
  double moved = 0;  // the engine's displacement bound: sum of the largest step lengths since the rebuild
  double t_kd = 0, t_halo = 0, t_f = 0, t_k = 0;
  std::int64_t rebuilds = 0;
  DriftStats ds;
  for (auto _ : st) {
    const auto t0 = Clock::now();
    kick_drift_all<3>(*s, ds);
    auto t1 = Clock::now();
    t_kd += std::chrono::duration<double>(t1 - t0).count();
    moved += std::sqrt(ds.step2);
    if (moved > 0.5 * s->sc.skin) {
      moved = 0;
      st.PauseTiming();
      s->rebuild();
      ++rebuilds;
      st.ResumeTiming();
      t1 = Clock::now();
    } else {
      s->slab->begin_update(s->p, s->with_v);
      s->slab->end_update(s->p);
    }
    const auto t2 = Clock::now();
    force();
    const auto t3 = Clock::now();
    kick_all<3>(*s);
    const auto t4 = Clock::now();
    t_halo += std::chrono::duration<double>(t2 - t1).count();
    t_f += std::chrono::duration<double>(t3 - t2).count();
    t_k += std::chrono::duration<double>(t4 - t3).count();
  }
  const double n = static_cast<double>(s->p.nlocal), it = static_cast<double>(st.iterations());
  const double nn = static_cast<double>(s->pairs()) / n, gpp = static_cast<double>(s->p.nghost) / n;
  const double b_kd = kKickDriftBytes3, b_f = 76.0 + 4.0 * nn, b_h = 192.0 * gpp, b_k = kKickBytes3;
  const double bpp = b_kd + b_f + b_h + b_k;
  auto floor_s = [&](double bytes) { return n * bytes / bw; };
  const double t_step = (t_kd + t_halo + t_f + t_k) / it;
  set_rates(st, n, n * bpp);
  st.counters["bytes_per_particle"] = bpp;
  st.counters["stream_GBps"] = bw * 1e-9;
  st.counters["floor_us"] = floor_s(bpp) * 1e6;
  st.counters["step_us"] = t_step * 1e6;
  st.counters["floor_ratio"] = t_step / floor_s(bpp);
  st.counters["kick_drift_ratio"] = t_kd / it / floor_s(b_kd);
  st.counters["halo_ratio"] = gpp > 0 ? t_halo / it / floor_s(b_h) : 0.0;
  st.counters["force_ratio"] = t_f / it / floor_s(b_f);
  st.counters["kick_ratio"] = t_k / it / floor_s(b_k);
  st.counters["force_share"] = t_f / it / t_step;
  st.counters["state_MiB"] = n * (9.0 * 8.0 + 3.0 * 8.0 + 8.0 + 4.0 + 4.0 * nn) / 1048576.0;
  st.counters["rebuilds"] = static_cast<double>(rebuilds);
}

// What a synchronization of the OpenMP team costs (microseconds per sync, counter us_per_sync), 1000 per iteration:
// variant 0 a parallel region (fork and join), 1 the runtime's barrier inside one region. On one thread both are
// nearly free.
void BM_TeamSync(benchmark::State& st, int variant) {
  constexpr int kSyncs = 1000;
  std::vector<std::int64_t> sink(static_cast<std::size_t>(omp_get_max_threads()) * 8, 0);
  double total = 0;
  for (auto _ : st) {
    const auto t0 = Clock::now();
    if (variant == 0) {
      for (int r = 0; r < kSyncs; ++r) {
#pragma omp parallel
        sink[static_cast<std::size_t>(omp_get_thread_num()) * 8] += r;
      }
    } else {
#pragma omp parallel
      {
        const int t = omp_get_thread_num();
        for (int r = 0; r < kSyncs; ++r) {
          sink[static_cast<std::size_t>(t) * 8] += r;
#pragma omp barrier
        }
      }
    }
    total += seconds_since(t0);
    benchmark::DoNotOptimize(sink.data());
  }
  st.counters["us_per_sync"] = 1e6 * total / (static_cast<double>(st.iterations()) * kSyncs);
  st.counters["threads"] = omp_get_max_threads();
}

// ------------------------------------------------------------------------------------------------------------
void register_all() {
  const std::int64_t n_kernel = g_small ? 4096 : 131072;
  const auto rt = [](benchmark::internal::Benchmark* b) {
    return b->UseRealTime()->Unit(benchmark::kMicrosecond);
  };
  const auto stream_n = static_cast<std::int64_t>(stream_elements());
  rt(benchmark::RegisterBenchmark("BM_StreamTriad", BM_StreamTriad))->Arg(stream_n);
  rt(benchmark::RegisterBenchmark("BM_StreamCopy", BM_StreamCopy))->Arg(stream_n);
  rt(benchmark::RegisterBenchmark("BM_CellSort", BM_CellSort))->Arg(n_kernel);
  rt(benchmark::RegisterBenchmark("BM_NeighborBuild", BM_NeighborBuild))->Arg(n_kernel);
  for (const auto& [name, variant] : {std::pair{"BM_TeamSync/fork_join", 0}, std::pair{"BM_TeamSync/omp_barrier", 1}})
    rt(benchmark::RegisterBenchmark(name, BM_TeamSync, variant));
  // Each specialization right after the general kernel on the same state (speedup_vs_general needs that
  // order).
  struct Spec {
    int variant;
    const char* label;
    void (*fn)(benchmark::State&, int);
  };
  // the flags the variants' scenes give (the default contact.damping is trapezoidal: kTrapezoidal with any damping)
  const Spec specs[] = {
      {0, "BM_ContactForce<3,full>", BM_ContactForce<3, kNormalDamping | kTangentialDamping | kTrapezoidal>},
      {1, "BM_ContactForce<3,normal>", BM_ContactForce<3, kNormalDamping | kTrapezoidal>},
      {2, "BM_ContactForce<3,elastic>", BM_ContactForce<3, 0u>},
      {3, "BM_ContactForce<2,full>", BM_ContactForce<2, kNormalDamping | kTangentialDamping | kTrapezoidal>},
      {4, "BM_ContactForce<3,clamp>", BM_ContactForce<3, kNormalDamping | kTangentialDamping | kClamp | kTrapezoidal>},
  };
  for (const Spec& sp : specs) {
    const std::string vname = variants()[static_cast<std::size_t>(sp.variant)].name;
    rt(benchmark::RegisterBenchmark(("BM_ContactForceGeneral/" + vname).c_str(), BM_ContactForceGeneral,
                                    sp.variant))
        ->Arg(n_kernel);
    rt(benchmark::RegisterBenchmark((std::string(sp.label) + "/" + vname).c_str(), sp.fn, sp.variant))
        ->Arg(n_kernel);
  }
  rt(benchmark::RegisterBenchmark("BM_Integrate", BM_Integrate))->Arg(n_kernel);
  register_task_benchmarks(g_small);
  rt(benchmark::RegisterBenchmark("BM_HaloPack", BM_HaloPack))->Arg(n_kernel);
  rt(benchmark::RegisterBenchmark("BM_DensityBinning", BM_DensityBinning))
      ->Args({n_kernel, 0})
      ->Args({n_kernel, 1})
      ->ArgNames({"N", "cic"});
  auto* spec = rt(benchmark::RegisterBenchmark("BM_Spectrum", BM_Spectrum));
  if (g_small)
    spec->Arg(16);
  else
    spec->Arg(32)->Arg(64)->Arg(128);
  auto* ck = rt(benchmark::RegisterBenchmark("BM_CheckpointWrite", BM_CheckpointWrite))
                 ->Unit(benchmark::kMillisecond);
  if (g_small)
    ck->Arg(10000);
  else
    ck->Arg(100000)->Arg(1000000);
  auto* step = rt(benchmark::RegisterBenchmark("BM_Step", BM_Step));
  if (g_small)
    step->Arg(4096);
  else
    step->Arg(32768)->Arg(262144);
}

}  // namespace
}  // namespace granular::bench

int main(int argc, char** argv) {
  int provided = 0;
  MPI_Init_thread(&argc, &argv, MPI_THREAD_SERIALIZED, &provided);
  // Our own flag, removed before Google Benchmark sees the arguments.
  int out = 1;
  for (int i = 1; i < argc; ++i) {
    if (std::strcmp(argv[i], "--granular_size=small") == 0)
      granular::bench::g_small = true;
    else if (std::strcmp(argv[i], "--granular_size=full") == 0)
      granular::bench::g_small = false;
    else
      argv[out++] = argv[i];
  }
  argc = out;
  granular::bench::register_all();
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) {
    MPI_Finalize();
    return 1;
  }
  int rc = 0;
  try {
    benchmark::RunSpecifiedBenchmarks();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "granular_bench: %s\n", e.what());
    rc = 1;
  }
  benchmark::Shutdown();
  MPI_Finalize();
  return rc;
}
