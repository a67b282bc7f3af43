// Haff's law (PHYSICS.md): a dilute gas (alpha = 0.01, N = 2197, L = 97.3) in a box below half the shear-mode
// length (L_perp = 221 in the paper convention) cools homogeneously: E ~ (1 + (t - t_s)/t_c)^-beta with beta = 2
// and t_c = t0 from the Enskog temperature at the window start t_s.
//
// Stiffness 1e4 (collisions 3.2x longer than the paper's, dt scaled to keep 25 steps per collision) at the
// paper's restitution 0.5985: the hard-sphere limit Haff's law describes holds just as well, at a third of the cost.
// Tolerances: two seeds; over three seeds the free-beta fit from t = 10 to 200 spread by 0.05 in beta (single-run
// fit errors are ~0.01, too small: the residuals are correlated), so |mean beta - 2| < 0.1; t_c of the beta = 2 fit
// within 5% of t0 (PHYSICS.md: LAMMPS gives 43.4 against 43.1).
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
