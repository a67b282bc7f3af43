#include <gtest/gtest.h>
#include <mpi.h>

#include <cmath>
#include <random>

#include "comm/collective.hpp"
#include "comm/exchange.hpp"

using namespace granular;

// The exact sum must not depend on how terms are split over ranks: compare the distributed sum with the sum of
// the same terms on one rank, bit for bit, for terms spanning many magnitudes.
TEST(Collective, ExactSumIndependentOfSplit) {
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  const int n = 10007;
  std::vector<double> all(n);
  std::mt19937_64 g(7);
  std::uniform_real_distribution<double> u(-1, 1);
  for (auto& t : all) t = u(g) * std::pow(10.0, static_cast<int>(u(g) * 8));
  int lo = static_cast<int>(static_cast<long>(n) * rank / size), hi = static_cast<int>(static_cast<long>(n) * (rank + 1) / size);
  double dist = comm::exact_sum(MPI_COMM_WORLD, all.data() + lo, hi - lo);
  double whole = 0;
  {
    comm::ExactAccumulator a;
    for (int i = n - 1; i >= 0; --i) a.add(all[i]);  // reverse order, too
    MPI_Comm self = MPI_COMM_SELF;
    whole = a.global(self);
  }
  EXPECT_EQ(dist, whole);
  long double ref = 0;
  for (double t : all) ref += t;
  EXPECT_NEAR(dist, static_cast<double>(ref), 1e-9 * std::fabs(static_cast<double>(ref)) + 1e-9);
}

// The accumulator adds trunc(x 2^60) exactly: checked against a slow reference (split into two exactly
// convertible halves) on values across the whole accepted range, both signs, tiny and subnormal ones included.
TEST(Collective, ExactAccumulatorAddsTruncatedFixedPoint) {
  std::mt19937_64 g(11);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<double> xs = {0.0, -0.0, 1.0, -1.0, 0x1p-60, -0x1p-60, 0x1p-61, 3 * 0x1p-61, 4.9e-324, -2.2e-308,
                            1099511627775.9998, -1099511627775.9998, 0x1p39, 0.1, -0.3};
  for (int i = 0; i < 20000; ++i) xs.push_back(u(g) * std::ldexp(1.0, static_cast<int>(u(g) * 100) - 55));
  for (double x : xs) {
    if (!(std::fabs(x) < 0x1p40)) continue;
    comm::ExactAccumulator a;
    a.add(x);
    const double s = x * 0x1p60;
    const double hi = std::trunc(s * 0x1p-64);
    const double lo = s - hi * 0x1p64;
    const comm::int128 want = (static_cast<comm::int128>(static_cast<long long>(hi)) << 64) + static_cast<comm::int128>(lo);
    EXPECT_TRUE(a.acc == want) << x;
  }
}

TEST(Collective, ExactSumRejectsHuge) {
  double big = 1e300;
  EXPECT_THROW(comm::exact_sum(MPI_COMM_WORLD, &big, 1), UnstableError);
}

TEST(Collective, AgreeSpreadsOneRanksError) {
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  InputError e("bad thing on the last rank");
  const Error* mine = rank == size - 1 ? &e : nullptr;
  try {
    comm::agree(MPI_COMM_WORLD, mine);
    FAIL() << "agree did not throw";
  } catch (const Error& got) {
    EXPECT_EQ(got.code, kExitInput);
    EXPECT_STREQ(got.what(), "bad thing on the last rank");
  }
  EXPECT_NO_THROW(comm::agree(MPI_COMM_WORLD, nullptr));
}

TEST(Collective, RedistributeConservesParticles) {
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  Particles p;
  p.dim = 3;
  const std::size_t n = 100 + 13 * rank;
  p.reserve_total(n);
  p.nlocal = n;
  std::vector<int> dest(n);
  for (std::size_t i = 0; i < n; ++i) {
    p.id[i] = 1000 * rank + i;
    for (int k = 0; k < 3; ++k) p.x[k][i] = p.v[k][i] = p.a[k][i] = static_cast<double>(p.id[i]) + k;
    dest[i] = static_cast<int>(p.id[i] % size);
  }
  std::int64_t total_before = 0;
  comm::exscan(MPI_COMM_WORLD, static_cast<std::int64_t>(n), &total_before);
  comm::redistribute(MPI_COMM_WORLD, p, dest);
  std::int64_t total_after = 0;
  comm::exscan(MPI_COMM_WORLD, static_cast<std::int64_t>(p.nlocal), &total_after);
  EXPECT_EQ(total_before, total_after);
  for (std::size_t i = 0; i < p.nlocal; ++i) {
    EXPECT_EQ(static_cast<int>(p.id[i] % size), rank);
    EXPECT_EQ(p.v[2][i], static_cast<double>(p.id[i]) + 2);
  }
}
