// The run's initial state: the jittered lattice with thermal velocities (init_lattice), a state file's particles
// (initial.from), and the check that a state file does not start with overlaps beyond stability.max_overlap.
#include "app/engine.hpp"

#include <cmath>
#include <filesystem>
#include <fmt/core.h>

#include "io/initial_state.hpp"
#include "kernels/errors.hpp"
#include "kernels/rng.hpp"

namespace granular::detail {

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
  // with room for the two ghost layers, so that the first rebuild does not regrow the arrays (a regrown array
  // leaves its old block as a hole in the heap: peak RSS)
  p_.reserve_total(n, 2 * n / static_cast<std::size_t>(std::max(1, slab_.grid().nl)));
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
  const double m = comm::all_reduced(comm_, local_max_overlap, comm::Reduce::Max);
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

}  // namespace granular::detail
