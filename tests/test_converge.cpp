// `granular converge` on a small scene: the observed orders of the restitution error are those of the schemes
// (half-step dashpot 1, trapezoidal 2, within 0.3), the elastic energy error is at least second order, and the
// csv has every column the issue names.
#include <gtest/gtest.h>
#include <mpi.h>

#include <fstream>
#include <nlohmann/json.hpp>

#include "app/converge.hpp"
#include "engine_util.hpp"

using namespace granular;

TEST(Converge, OrdersOfTheErrors) {
  ConvergeOptions o;
  o.sets = {"system.particles=2000"};
  o.out_dir = granular::testing::temp_dir(MPI_COMM_WORLD, "converge");
  ASSERT_EQ(run_converge(MPI_COMM_WORLD, o), 0);
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  if (rank != 0) return;
  std::ifstream in(o.out_dir + "/converge.json");
  const auto j = nlohmann::json::parse(in);
  EXPECT_NEAR(j["orders"]["restitution_error_half_step"].get<double>(), 1.0, 0.3);
  EXPECT_NEAR(j["orders"]["restitution_error_trapezoidal"].get<double>(), 2.0, 0.3);
  EXPECT_NEAR(j["orders"]["restitution_error"].get<double>(), 2.0, 0.3);  // the default scheme is trapezoidal
  EXPECT_GT(j["orders"]["energy_error"].get<double>(), 1.7);
  std::ifstream csv(o.out_dir + "/converge.csv");
  std::string header;
  std::getline(csv, header);
  for (const char* col : {"dt", "steps_per_collision", "restitution_error", "energy_error", "observable_error",
                          "max_overlap", "wall_seconds_per_time"})
    EXPECT_NE(header.find(col), std::string::npos) << col;
  int rows = 0;
  for (std::string line; std::getline(csv, line);) ++rows;
  EXPECT_EQ(rows, 5);
}
