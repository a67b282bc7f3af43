// Internal to the cell kernels (kernels/cell_sort.cpp, kernels/activity.cpp): the permutation of the owned
// particles that the cell sort and the wake partition share. Not for other callers.
#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

#include "kernels/particles.hpp"

namespace granular::detail {

// Particle b + q takes the id, x, v (and a, when accel_live) of particle order[q], q < m (order: indices into the
// particles); the others keep theirs. With a live, each array goes through one scratch array of m doubles (the ids
// as bit copies) and back. With a dead, x and v are each gathered straight into a[0]'s storage (the untouched
// [0, b) and [b + m, total) copied along), which then trades places with the array: one pass per array instead of
// two, and no scratch; the ids still go through a[0] and back (it holds at least nlocal + nghost + 8 doubles).
void permute_owned(Particles& p, const std::uint32_t* order, std::size_t b, std::size_t m,
                   std::vector<double>& scratch, bool accel_live);

}  // namespace granular::detail
