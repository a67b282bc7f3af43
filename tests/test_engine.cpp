// Engine invariants on the communicator the test runs on (ctest runs it on 1-4 ranks and 1-2 threads).
#include <gtest/gtest.h>
#include <mpi.h>
#include <omp.h>

#include <cmath>
#include <filesystem>

#include <fmt/core.h>

#include "comm/collective.hpp"
#include "engine_util.hpp"
#include "io/checkpoint.hpp"
#include "kernels/force.hpp"

using namespace granular;
using namespace granular::testing;

namespace {

// A small, fairly dense scene with many collisions, migrations and rebuilds in 1500 steps.
std::vector<std::string> busy_scene() {
  return {"system.particles=3000", "system.volume_fraction=0.15", "run.steps=1500", "analysis.enabled=false",
          "output.checkpoint_at_end=false"};
}

std::string bcast_string(std::string s, int root, MPI_Comm comm) {
  int n = static_cast<int>(s.size());
  MPI_Bcast(&n, 1, MPI_INT, root, comm);
  s.resize(n);
  MPI_Bcast(s.data(), n, MPI_CHAR, root, comm);
  return s;
}

// The busy scene by work (the reference: even layers, equal shares, no measured times), then by time with the test
// hooks `hooks` (which scale one rank's measure, as a slower core would) and the extra keys.
// Both must run, and end in the same bits.
std::pair<RunOut, RunOut> by_work_and_slowed(const TestHooks& hooks, const std::vector<std::string>& extra,
                                             const std::string& tag) {
  auto s = busy_scene();
  s.push_back("balance.by=work");
  RunOut ref = run_scene(MPI_COMM_WORLD, s, tag + "_ref");
  s.back() = "balance.by=time";
  s.insert(s.end(), extra.begin(), extra.end());
  RunOut bal = run_scene(MPI_COMM_WORLD, s, tag + "_slow", "", hooks);
  EXPECT_EQ(ref.rc, 0);
  EXPECT_EQ(bal.rc, 0);
  EXPECT_EQ(bal.hash, ref.hash) << tag;
  return {ref, bal};
}

}  // namespace

// The final state is bitwise the same on this run's ranks x threads as on one rank with one thread.
TEST(Engine, StateHashIndependentOfDecomposition) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  const RunOut world = run_scene(MPI_COMM_WORLD, busy_scene(), "hash_world");
  ASSERT_EQ(world.rc, 0);
  MPI_Comm solo;
  MPI_Comm_split(MPI_COMM_WORLD, rank == 0 ? 0 : MPI_UNDEFINED, 0, &solo);
  std::string ref;
  if (rank == 0) {
    const int threads = omp_get_max_threads();
    omp_set_num_threads(1);
    const RunOut one = run_scene(solo, busy_scene(), "hash_one");
    omp_set_num_threads(threads);
    ASSERT_EQ(one.rc, 0);
    ref = one.hash;
    MPI_Comm_free(&solo);
  }
  ref = bcast_string(ref, 0, MPI_COMM_WORLD);
  EXPECT_EQ(world.hash.size(), 32u);
  EXPECT_EQ(world.hash, ref);
  // the report carries the same digest
  if (rank == 0) {
    EXPECT_EQ(read_report(world.dir)["state_hash"].get<std::string>(), world.hash);
  }
}

// Every column of series.csv (the energies, the density statistics, the spectrum's lambda and K_max, the PDF's
// tail, the fractal dimensions) is the same text on this run's ranks x threads as on one rank with one thread:
// the density grid's sums and the spectrum's shells are exact sums. Nearest-grid-point and cloud-in-cell, 3D and
// 2D.
TEST(Engine, SeriesIndependentOfDecomposition) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  const std::vector<std::vector<std::string>> variants = {
      {}, {"analysis.density=cic"}, {"system.dimension=2", "system.volume_fraction=0.3", "analysis.grid=24"}};
  MPI_Comm solo;
  MPI_Comm_split(MPI_COMM_WORLD, rank == 0 ? 0 : MPI_UNDEFINED, 0, &solo);
  int v = 0;
  for (const auto& extra : variants) {
    auto s = busy_scene();
    s.insert(s.end(), {"analysis.enabled=true", "analysis.samples=10", "analysis.grid=12"});
    s.insert(s.end(), extra.begin(), extra.end());
    const RunOut world = run_scene(MPI_COMM_WORLD, s, "series_world");
    ASSERT_EQ(world.rc, 0) << "variant " << v;
    if (rank == 0) {
      const int threads = omp_get_max_threads();
      omp_set_num_threads(1);
      const RunOut one = run_scene(solo, s, "series_one");
      omp_set_num_threads(threads);
      ASSERT_EQ(one.rc, 0) << "variant " << v;
      const std::vector<char> a = file_bytes(world.dir + "/series.csv"), b = file_bytes(one.dir + "/series.csv");
      EXPECT_GT(a.size(), 500u) << "variant " << v;
      EXPECT_TRUE(a == b) << "series.csv differs from one rank's, variant " << v;
    }
    ++v;
  }
  if (rank == 0) MPI_Comm_free(&solo);
}

// Moving the slab boundaries (rebalancing at every rebuild that can improve the split, by particle count or by
// work) changes which rank owns what, never the bits: same hash as the run with the default balance settings.
TEST(Engine, RebalancingKeepsTheBits) {
  auto s = busy_scene();
  const RunOut ref = run_scene(MPI_COMM_WORLD, s, "balance_ref");
  s.push_back("balance.threshold=1.0");
  s.push_back("balance.every=1");
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  for (const char* by : {"particles", "work", "time"}) {
    auto sb = s;
    sb.push_back(std::string("balance.by=") + by);
    const RunOut bal = run_scene(MPI_COMM_WORLD, sb, std::string("balance_") + by);
    ASSERT_EQ(bal.rc, 0);
    EXPECT_EQ(bal.hash, ref.hash) << by;
    if (rank == 0 && size > 1) {
      const auto rep = read_report(bal.dir);
      EXPECT_EQ(rep["balance"]["by"].get<std::string>(), by);
      // by particles (a lattice start, little motion): never worse than the even split of layers it started from
      if (std::string(by) == "particles") {
        EXPECT_LE(rep["balance"]["load_max_over_avg_last"].get<double>(),
                  rep["balance"]["load_max_over_avg_first"].get<double>() + 1e-12);
      }
      if (size == 3) {
        EXPECT_GT(rep["balance"]["rebalances"].get<long>(), 0) << by;  // the path is exercised
      }
    }
  }
}

// balance.by = time: a rank whose compute takes 10x as long per unit of work (the slow_rank test hook scales the
// measure of the last rank, as a core 10x slower would) ends with fewer layers than the even split gave it, less
// than half the others' mean, and the same bits. (Not asserted: the predicted max/avg after the move; with ranks
// oversubscribed on the CI's cores the measures themselves vary by more than the threshold.)
TEST(Engine, BalanceByTimeGivesASlowRankLess) {
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  if (size < 2) GTEST_SKIP() << "needs 2 or more ranks";
  TestHooks slow;
  slow.slow_rank = size - 1;
  slow.slow_factor = 10;
  const auto [ref, bal] = by_work_and_slowed(slow, {"balance.every=2"}, "tbal");
  if (rank == 0) {
    const auto rep = read_report(bal.dir);
    const auto even = read_report(ref.dir)["balance"]["layer_start"].get<std::vector<int>>();
    const auto ls = rep["balance"]["layer_start"].get<std::vector<int>>();
    ASSERT_EQ(ls.size(), static_cast<std::size_t>(size + 1));
    const int last = ls[size] - ls[size - 1], last_even = even[size] - even[size - 1];
    // ten times the time per unit: its weight is capped at 4x the mean, so about a quarter of the others' layers
    // (asserted: less than half; with ranks oversubscribed on the CI's cores the other measures vary too)
    EXPECT_LT(last, last_even);
    EXPECT_LT(last * 2, (ls[size - 1] - ls[0]) / (size - 1)) << "last rank's layers " << last;
    EXPECT_GT(rep["balance"]["rebalances"].get<long>(), 0);
  }
}

// Sleeping (the wake buckets, with each sleeper's own step in its key) skips work, never a contact: a dilute gas in
// which most particles sleep most of the time ends in the same bits as with every particle awake at every step
// (the wake_all hook), here and with the test's ranks x threads. Also in 2D, elastic, without the free-flight gate
// and with a fixed skin.
TEST(Engine, SleepersKeepTheBits) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  const std::vector<std::vector<std::string>> variants = {
      {}, {"system.dimension=2", "system.volume_fraction=0.2"},
      {"contact.normal_damping=0", "contact.tangential_damping=0"}, {"neighbor.free_flight=false"},
      {"neighbor.adapt_steps=0"}, {"system.volume_fraction=0.15"}};
  int v = 0;
  for (const auto& extra : variants) {
    std::vector<std::string> s = {"system.particles=3000", "system.volume_fraction=0.074", "run.steps=1500",
                                  "analysis.enabled=false", "output.checkpoint_at_end=false"};
    s.insert(s.end(), extra.begin(), extra.end());
    const RunOut asleep = run_scene(MPI_COMM_WORLD, s, "sleep");
    TestHooks all;
    all.wake_all = true;
    const RunOut awake = run_scene(MPI_COMM_WORLD, s, "awake", "", all);
    ASSERT_EQ(asleep.rc, 0) << "variant " << v;
    ASSERT_EQ(awake.rc, 0) << "variant " << v;
    EXPECT_EQ(asleep.hash, awake.hash) << "variant " << v;
    if (rank == 0) {  // the comparison means something only if many particles did sleep
      EXPECT_LT(read_report(asleep.dir)["active_fraction"].get<double>(), 0.5) << "variant " << v;
      EXPECT_EQ(read_report(awake.dir)["active_fraction"].get<double>(), 1.0) << "variant " << v;
    }
    ++v;
  }
}

// A sleeper's own share of M holds because M grows by at least the longest step at the rebuild, even once that
// particle has slowed: here the fastest pair collides at once (so the largest step falls below it for the rest of
// the run), and a slower pair of sleepers, 0.7 times as fast, meets 30 steps later, when M would have grown by
// about 0.7 of that. Same bits as with every particle awake, on the test's ranks x threads, and the slow pair met.
TEST(Engine, SleepersKeepTheBitsAfterTheFastestSlows) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  const std::string dir = temp_dir(MPI_COMM_WORLD, "sleep_slow");
  const double L = 30.0, dt = 4e-4, fast = 10.0, slow = 7.0;
  Particles p;
  p.dim = 3;
  if (rank == 0) {
    p.reserve_total(8);
    // id, x, y, vx: the fast pair 0.01 apart, the slow pair 30 steps of closing apart (gap 30 x 2 slow dt)
    const double gap = 30.0 * 2.0 * slow * dt;
    const double rows[4][4] = {{0, 5.0, 5.0, fast}, {1, 7.01, 5.0, -fast}, {2, 5.0, 20.0, slow},
                               {3, 7.0 + gap, 20.0, -slow}};
    for (std::size_t q = 0; q < 4; ++q) {
      p.id[q] = static_cast<std::uint64_t>(rows[q][0]);
      p.x[0][q] = rows[q][1];
      p.x[1][q] = rows[q][2];
      p.x[2][q] = 15.0;
      p.v[0][q] = rows[q][3];
      p.v[1][q] = p.v[2][q] = 0.0;
      for (int k = 0; k < 3; ++k) p.a[k][q] = 0.0;
    }
    p.nlocal = 4;
  }
  CheckpointMeta meta;
  meta.step = 0;
  meta.dim = 3;
  meta.box = L;
  meta.particles = 4;
  meta.scene_toml = fmt::format("[system]\nparticles = 4\nbox = {}\n[run]\ndt = {}\n", L, dt);
  const std::string ckpt = write_checkpoint(MPI_COMM_WORLD, dir + "/start", p, meta, 0);
  const std::vector<std::string> s = {"run.steps=200", "analysis.enabled=false", "output.checkpoint_at_end=false"};
  const RunOut asleep = run_scene(MPI_COMM_WORLD, s, dir + "/asleep", ckpt);
  TestHooks all;
  all.wake_all = true;
  const RunOut awake = run_scene(MPI_COMM_WORLD, s, dir + "/awake", ckpt, all);
  ASSERT_EQ(asleep.rc, 0);
  ASSERT_EQ(awake.rc, 0);
  EXPECT_EQ(asleep.hash, awake.hash);
  for (std::size_t i = 0; i < awake.state.nlocal; ++i)  // both pairs met: each particle now moves the other way
    EXPECT_EQ(awake.state.v[0][i] > 0.0, awake.state.id[i] % 2 == 1) << "particle " << awake.state.id[i];
}

// The force loop's free-flight gate (neighbor.free_flight, kernels/force.hpp FreeFlight) skips entries, never a
// contact: the busy scene (many collisions, so many particles leave free flight during an interval) ends in the same
// bits with the gate on and off, here and with the test's ranks x threads.
// Also in 2D, for an elastic gas (contacts last, v is not sent to ghosts) and with the clamped force.
TEST(Engine, FreeFlightGateKeepsTheBits) {
  const std::vector<std::vector<std::string>> variants = {
      {}, {"system.dimension=2", "system.volume_fraction=0.3"},
      {"contact.normal_damping=0", "contact.tangential_damping=0"}, {"contact.clamp=true"}};
  int v = 0;
  for (const auto& extra : variants) {
    auto s = busy_scene();
    s.insert(s.end(), extra.begin(), extra.end());
    const RunOut on = run_scene(MPI_COMM_WORLD, s, "ff_on");
    s.push_back("neighbor.free_flight=false");
    const RunOut off = run_scene(MPI_COMM_WORLD, s, "ff_off");
    ASSERT_EQ(on.rc, 0) << "variant " << v;
    ASSERT_EQ(off.rc, 0) << "variant " << v;
    EXPECT_EQ(on.hash, off.hash) << "variant " << v;
    ++v;
  }
}

// The skin that adapts (neighbor.adapt_steps) changes which pairs are listed and when the lists are renewed, never
// a bit: the same state hash with it off (the fixed neighbor.skin) and with lists aimed at 3 and 50 steps, in 3D and
// 2D, with the free-flight gate on and off; and the skin did shrink (n = 3 rebuilds several times as often).
TEST(Engine, AdaptiveSkinKeepsTheBits) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  for (const bool two_d : {false, true})
    for (const bool flight : {true, false}) {
      auto s = busy_scene();
      if (two_d) s.insert(s.end(), {"system.dimension=2", "system.volume_fraction=0.3"});
      s.push_back(flight ? "neighbor.free_flight=true" : "neighbor.free_flight=false");
      std::vector<RunOut> runs;
      for (const char* n : {"neighbor.adapt_steps=0", "neighbor.adapt_steps=3", "neighbor.adapt_steps=50"}) {
        auto t = s;
        t.push_back(n);
        runs.push_back(run_scene(MPI_COMM_WORLD, t, "adapt"));
      }
      const std::string what = std::string(two_d ? "2D" : "3D") + (flight ? ", free flight" : ", no free flight");
      for (const RunOut& r : runs) ASSERT_EQ(r.rc, 0) << what;
      EXPECT_EQ(runs[1].hash, runs[0].hash) << what;
      EXPECT_EQ(runs[2].hash, runs[0].hash) << what;
      if (rank != 0) continue;
      const long fixed = read_report(runs[0].dir)["rebuilds"].get<long>();
      const long adapted = read_report(runs[1].dir)["rebuilds"].get<long>();
      EXPECT_GT(adapted, 3 * fixed) << what << ": the skin did not adapt";
    }
}

// The step's task graph gives the same bits, series, counters and stop whatever the blocks and the order its tasks
// are created and run in: the reference (the default tasks.block: one segment per thread) against small blocks (64 and
// 300 particles: dozens of blocks, each with several neighbours) created in an order shuffled per step, each task
// after a random pause of a few microseconds when threads share the graph (tasks.order_seed), so that blocks run in
// many orders and on many threads. With analysis samples, a checkpoint every 250 steps, the free-flight gate on and
// off, and a signal at step 777. The slabs are cut by work, the same in every run: which particles sleep depends on
// the cut (a pair split between ranks wakes on the one-sided bound), and by time it follows the clock.
TEST(Engine, TaskOrderAndBlocksChangeNoBit) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  for (const bool flight : {true, false})
    for (const bool signal : {false, true}) {
      auto s = busy_scene();
      s.back() = "output.checkpoint_at_end=true";
      s.insert(s.end(),
               {"analysis.enabled=true", "analysis.samples=12", "output.checkpoint_steps=250",
                "balance.by=work", flight ? "neighbor.free_flight=true" : "neighbor.free_flight=false"});
      TestHooks hooks;
      if (signal) hooks.signal_at_step = 777;
      const RunOut ref = run_scene(MPI_COMM_WORLD, s, "tasks_ref", "", hooks);
      std::vector<RunOut> runs;
      for (const char* v : {"tasks.block=64,tasks.order_seed=7", "tasks.block=300,tasks.order_seed=12345"}) {
        auto t = s;
        const std::string kv = v;
        t.push_back(kv.substr(0, kv.find(',')));
        t.push_back(kv.substr(kv.find(',') + 1));
        runs.push_back(run_scene(MPI_COMM_WORLD, t, "tasks_shuffled", "", hooks));
      }
      const std::string what = std::string(flight ? "free flight" : "no free flight") + (signal ? ", signal" : "");
      ASSERT_EQ(ref.rc, 0) << what;
      for (const RunOut& r : runs) {
        ASSERT_EQ(r.rc, 0) << what;
        EXPECT_EQ(r.hash, ref.hash) << what;
        if (rank != 0) continue;
        const auto a = read_report(ref.dir), b = read_report(r.dir);
        EXPECT_GT(b["tasks"]["executed"].get<std::uint64_t>(), a["tasks"]["executed"].get<std::uint64_t>()) << what;
        for (const char* key : {"steps", "rebuilds", "active_fraction", "stop_reason", "last_checkpoint"}) {
          // (the checkpoint's path names its run's folder)
          if (std::string(key) == "last_checkpoint")
            EXPECT_EQ(std::filesystem::path(a[key].get<std::string>()).filename(),
                      std::filesystem::path(b[key].get<std::string>()).filename()) << what;
          else
            EXPECT_EQ(a[key].dump(), b[key].dump()) << key << ", " << what;
        }
        EXPECT_EQ(b["steps"].get<std::int64_t>(), signal ? 777 : 1500) << what;
        const std::vector<char> sa = file_bytes(ref.dir + "/series.csv"), sb = file_bytes(r.dir + "/series.csv");
        EXPECT_GT(sa.size(), 100u) << what;
        EXPECT_TRUE(sa == sb) << "series.csv differs, " << what;
      }
    }
}

// Inelastic many-body run: particle count and ids conserved under migration, total momentum zero to round-off.
TEST(Engine, ParticlesAndMomentumConserved) {
  const RunOut r = run_scene(MPI_COMM_WORLD, busy_scene(), "momentum");
  ASSERT_EQ(r.rc, 0);
  const Particles& p = r.state;
  long n = static_cast<long>(p.nlocal), ntot = 0;
  MPI_Allreduce(&n, &ntot, 1, MPI_LONG, MPI_SUM, MPI_COMM_WORLD);
  EXPECT_EQ(ntot, 3000);
  // ids 0..N-1 each exactly once: count, sum and sum of squares
  unsigned long long s1 = 0, s2 = 0, t1 = 0, t2 = 0;
  for (std::size_t i = 0; i < p.nlocal; ++i) {
    s1 += p.id[i];
    s2 += p.id[i] * p.id[i];
  }
  MPI_Allreduce(&s1, &t1, 1, MPI_UNSIGNED_LONG_LONG, MPI_SUM, MPI_COMM_WORLD);
  MPI_Allreduce(&s2, &t2, 1, MPI_UNSIGNED_LONG_LONG, MPI_SUM, MPI_COMM_WORLD);
  EXPECT_EQ(t1, 2999ull * 3000 / 2);
  EXPECT_EQ(t2, 2999ull * 3000 * 5999 / 6);
  // momentum: started at zero exactly (exact mean removal); pair forces are antisymmetric bit for bit, so what
  // remains is the rounding of the per-particle sums: far below one particle's thermal momentum (2)
  for (int k = 0; k < 3; ++k) {
    const double P = comm::exact_sum(MPI_COMM_WORLD, p.v[k].data(), p.nlocal);
    EXPECT_LT(std::fabs(P), 1e-9) << "component " << k;
  }
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  if (rank == 0) {
    const auto rep = read_report(r.dir);
    EXPECT_GT(rep["rebuilds"].get<long>(), 2);
    EXPECT_GT(rep["energy"]["initial"].get<double>(), rep["energy"]["final"].get<double>());
    if (rep["ranks"].get<int>() > 1) {
      EXPECT_GT(rep["comm"]["migrated"].get<long>(), 0);
    }
  }
}

// Elastic gas (gamma = gamma_s = 0): kinetic + elastic contact energy is kept up to the integrator's error
// (velocity Verlet: bounded, O(dt^2); 25 steps per collision). Tolerance 2e-4 relative for the total, and the
// kinetic energy alone moves by at most the stored elastic energy (1%).
TEST(Engine, ElasticGasKeepsItsEnergy) {
  std::vector<std::string> s = {"system.particles=4000", "contact.normal_damping=0", "contact.tangential_damping=0",
                                "run.steps=4000", "analysis.enabled=false", "output.checkpoint_at_end=false",
                                "analysis.spacing=linear", "analysis.samples=20"};
  const RunOut r = run_scene(MPI_COMM_WORLD, s, "elastic");
  ASSERT_EQ(r.rc, 0);
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  if (rank != 0) return;
  const auto E = series_column(r.dir, "E");
  const auto E_el = series_column(r.dir, "E_el");
  const auto contacts = series_column(r.dir, "contacts");
  ASSERT_GE(E.size(), 20u);
  ASSERT_EQ(E_el.size(), E.size());
  double worst = 0, worst_total = 0, total_contacts = 0;
  for (std::size_t i = 0; i < E.size(); ++i) {
    worst = std::max(worst, std::fabs(E[i] - E[0]) / E[0]);
    worst_total = std::max(worst_total, std::fabs(E[i] + E_el[i] - E[0] - E_el[0]) / E[0]);
    total_contacts += contacts[i];
  }
  EXPECT_LT(worst, 0.01);
  EXPECT_LT(worst_total, 2e-4);  // measured 2.3e-5
  EXPECT_GT(total_contacts, 0) << "the test needs collisions to mean anything";
}

// A cold gas whose lists outlive the free-flight claim's cap: pairs closing head-on so slowly (each particle 2e-6
// a step) that the displacement bound stays below half the skin for all 66000 steps (one list for the whole run),
// with first touches n* from 64990 to 65600 evaluations after the rebuild, across the cap of 65535. The gate must
// not skip one of those contacts: the same bits with the gate on and off, and every pair has collided (its
// particles move apart at the end). The state is written as a checkpoint and continued.
TEST(Engine, FreeFlightGateKeepsTheBitsPastItsCap) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  const std::string dir = temp_dir(MPI_COMM_WORLD, "ff_cold");
  const double L = 40.0, dt = 4e-4, speed = 5e-3, two_r = 2.0;
  const double rho = free_flight_radius(two_r, L, 3);
  const std::vector<double> targets = {64990.3, 65020.1, 65090.7, 65250.2, 65400.5, 65500.9, 65534.4, 65600.8};
  Particles p;
  p.dim = 3;
  if (rank == 0) {  // rank 0 holds them all; the writer puts them in id order
    p.reserve_total(2 * targets.size());
    for (std::size_t c = 0; c < targets.size(); ++c) {
      const double d = rho + targets[c] * 2.0 * speed * dt;
      const double x = 5.0 + 10.0 * static_cast<double>(c % 4), y = c < 4 ? 10.0 : 30.0;
      for (std::size_t e = 0; e < 2; ++e) {
        const std::size_t q = 2 * c + e;
        p.id[q] = q;
        p.x[0][q] = x;
        p.x[1][q] = e == 0 ? y : y + d;
        p.x[2][q] = 20.0;
        p.v[0][q] = p.v[2][q] = 0.0;
        p.v[1][q] = e == 0 ? speed : -speed;
        for (int k = 0; k < 3; ++k) p.a[k][q] = 0.0;
      }
    }
    p.nlocal = 2 * targets.size();
  }
  CheckpointMeta meta;
  meta.step = 0;
  meta.dim = 3;
  meta.box = L;
  meta.particles = static_cast<std::int64_t>(2 * targets.size());
  meta.scene_toml = fmt::format("[system]\nparticles = {}\nbox = {}\n[run]\ndt = {}\n", meta.particles, L, dt);
  const std::string ckpt = write_checkpoint(MPI_COMM_WORLD, dir + "/start", p, meta, 0);
  // (the fixed skin: one that adapts would renew the lists long before the claims run out)
  const std::vector<std::string> s = {"run.steps=66000", "analysis.enabled=false", "output.checkpoint_at_end=false",
                                      "neighbor.adapt_steps=0"};
  auto with = [&](const char* flight) {
    auto v = s;
    v.push_back(flight);
    return v;
  };
  const RunOut on = run_scene(MPI_COMM_WORLD, with("neighbor.free_flight=true"), dir + "/on", ckpt);
  const RunOut off = run_scene(MPI_COMM_WORLD, with("neighbor.free_flight=false"), dir + "/off", ckpt);
  ASSERT_EQ(on.rc, 0);
  ASSERT_EQ(off.rc, 0);
  EXPECT_EQ(on.hash, off.hash);
  if (rank == 0) {
    EXPECT_EQ(read_report(on.dir)["rebuilds"].get<long>(), 1) << "the lists must live the whole run";
  }
  // every pair has met: its lower particle (even id) now moves down
  for (std::size_t i = 0; i < off.state.nlocal; ++i) {
    if (off.state.id[i] % 2 == 0) {
      EXPECT_LT(off.state.v[1][i], 0.0) << "particle " << off.state.id[i];
    }
  }
}
