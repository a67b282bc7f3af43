// Theory checks on whole runs (docs/PHYSICS.md). Haff's law: a dilute gas (alpha = 0.01, N = 2197, L = 97.3) in a box below half the shear-mode
// length (L_perp = 221 in the paper convention) cools homogeneously: E ~ (1 + (t - t_s)/t_c)^-beta with beta = 2
// and t_c = t0 from the Enskog temperature at the window start t_s.
//
// Stiffness 1e4 (collisions 3.2x longer than the paper's, dt scaled to keep 25 steps per collision) at the
// paper's restitution 0.5985: the hard-sphere limit Haff's law describes holds just as well, at a third of the cost.
// Tolerances: two seeds; over three seeds the free-beta fit from t = 10 to 200 spread by 0.05 in beta (single-run
// fit errors are ~0.01, too small: the residuals are correlated), so |mean beta - 2| < 0.1; t_c of the beta = 2 fit
// within 5% of t0 (LAMMPS on the same scene gives 43.4 against 43.1).
#include <gtest/gtest.h>
#include <mpi.h>

#include <cmath>

#include "engine_util.hpp"

using namespace granular;
using namespace granular::testing;

TEST(Haff, DiluteGasCoolsAsHaffsLaw) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  double beta_sum = 0;
  for (int seed : {1, 3}) {
    const std::vector<std::string> s = {
        "system.particles=2197", "system.volume_fraction=0.01", "contact.stiffness=1e4", "contact.restitution=0.5985",
        "run.dt=1.25e-3", "run.t_end=200", "analysis.enabled=false", "analysis.spacing=linear",
        "analysis.samples=100", "analysis.fit_start=10", "output.checkpoint_at_end=false",
        "initial.seed=" + std::to_string(seed)};
    const RunOut r = run_scene(MPI_COMM_WORLD, s, "haff");
    ASSERT_EQ(r.rc, 0);
    if (rank != 0) continue;
    const auto fit = read_report(r.dir)["fit"];
    ASSERT_FALSE(fit["beta"].is_null());
    beta_sum += fit["beta"].get<double>();
    const double tc = fit["t_c_beta2"].get<double>(), t0 = fit["t_c_haff_beta2"].get<double>();
    EXPECT_NEAR(tc / t0, 1.0, 0.05) << "seed " << seed << ": t_c " << tc << " against Haff/Enskog " << t0;
    EXPECT_GT(fit["points"].get<int>(), 80);
  }
  if (rank == 0) {
    EXPECT_NEAR(beta_sum / 2, 2.0, 0.1);
  }
}

// In 2D the flux-weighted tangential share of a collision's energy is half the normal one, so
// eps_2D = (1 - r_n^2) + (1 - r_s^2)/2 (docs/PHYSICS.md). A dilute 2D gas (4096 disks, area fraction 0.02,
// r = 0.9, L = 802, homogeneous over the run) cools with beta = 2 and the beta = 2 fit's t_c matches
// 2d / (eps_2D omega) from the Henderson collision frequency. With the 3D eps the prediction would be 3/4 of it
// (ratio 1.35 here). Tolerance 6%: three seeds gave 1.022-1.030 (1.00-1.05 at 1024 disks); the 3D test allows 5%.
TEST(Haff, TwoDimensionalGasCoolsWithTheTwoDimensionalEps) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  double beta_sum = 0;
  for (int seed : {1, 3}) {
    const std::vector<std::string> s = {
        "system.dimension=2", "system.particles=4096", "system.volume_fraction=0.02", "contact.stiffness=1e4",
        "contact.restitution=0.9", "run.dt=1.25e-3", "run.t_end=600", "analysis.enabled=false",
        "analysis.spacing=linear", "analysis.samples=100", "analysis.fit_start=30", "output.checkpoint_at_end=false",
        "initial.seed=" + std::to_string(seed)};
    const RunOut r = run_scene(MPI_COMM_WORLD, s, "haff2d");
    ASSERT_EQ(r.rc, 0);
    if (rank != 0) continue;
    const auto rep = read_report(r.dir);
    const auto fit = rep["fit"];
    ASSERT_FALSE(fit["beta"].is_null());
    beta_sum += fit["beta"].get<double>();
    const double rn = rep["restitution"]["normal"].get<double>(), rs = rep["restitution"]["tangential"].get<double>();
    EXPECT_NEAR(rep["haff"]["eps"].get<double>(), (1 - rn * rn) + (1 - rs * rs) / 2, 1e-12);
    const double tc = fit["t_c_beta2"].get<double>(), t0 = fit["t_c_haff_beta2"].get<double>();
    EXPECT_NEAR(tc / t0, 1.0, 0.06) << "seed " << seed << ": t_c " << tc << " against Haff/Enskog " << t0;
  }
  if (rank == 0) {
    EXPECT_NEAR(beta_sum / 2, 2.0, 0.1);
  }
}

// A start lattice the density boxes divide: the default scene's 32^3 sites on its 16^3 sub-boxes hold 8 each, so
// the t = 0 sample has delta rho^2 = 0 exactly (drho2_excess = -1/8, minus the shot noise); the same run on 10^3
// boxes (27 to 64 sites each) does not.
TEST(Analysis, AlignedSceneStartsWithEqualCounts) {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  for (int grid : {16, 10}) {
    const std::vector<std::string> s = {"run.steps=2", "analysis.samples=2", "analysis.fields=false",
                                        "analysis.snapshot=false", "output.checkpoint_at_end=false",
                                        "analysis.grid=" + std::to_string(grid)};
    const RunOut r = run_scene(MPI_COMM_WORLD, s, "aligned");
    ASSERT_EQ(r.rc, 0);
    if (rank != 0) continue;
    const auto t = series_column(r.dir, "t"), d = series_column(r.dir, "drho2"), x = series_column(r.dir, "drho2_excess");
    ASSERT_FALSE(t.empty());
    ASSERT_EQ(t[0], 0.0);
    if (grid == 16) {
      EXPECT_EQ(d[0], 0.0);
      EXPECT_EQ(x[0], -1.0 / 8);
    } else {
      EXPECT_GT(d[0], 0.01);
    }
  }
}
