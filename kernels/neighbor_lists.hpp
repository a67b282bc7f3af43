// Verlet neighbour lists of one rank (no MPI): NeighborLists and build_neighbor_lists, which fills them from the
// cell grid (kernels/cell_grid.hpp) and the cell starts (index_cells, kernels/cell_sort.hpp).
#pragma once
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "kernels/cell_grid.hpp"
#include "kernels/particles.hpp"

namespace granular {

struct NeighborLists {
  // per local cell in storage order (CellGrid::slot), plus one: cell c holds particles [cell_start[c],
  // cell_start[c + 1]) (owned layers 1..nl, then ghost layer 0, then ghost layer nl+1)
  std::vector<std::uint32_t> cell_start;
  std::vector<std::uint32_t> offset;    // per owned particle i: neighbours in index[offset[i], offset[i+1])
  std::vector<std::uint32_t> index;     // local particle indices (owned or ghost), sorted by global id
  // Optional, per entry (filled by the engine at a rebuild): a lower bound on half the entry's gap, (r - 2R) / 2 at
  // the rebuild. While the displacement bound M is below it the pair cannot touch, so the force loop skips it.
  std::vector<float> gap;
  // Optional, per entry (filled by the engine at a rebuild): the free-flight steps (kernels/force.hpp FreeFlight).
  std::vector<std::uint16_t> flight;
  std::size_t entries_hint = 0;  // entries of the previous lists (a caller that frees them early sets it)
  std::vector<std::vector<std::uint32_t>> thread_buffers;  // reused by build_neighbor_lists
  std::vector<std::uint32_t> offset_scratch, index_scratch;  // reused by partition_by_key
};

// Builds full neighbour lists (each pair in both particles' lists) of pairs closer than rlist, each list
// sorted by global id: the canonical summation order that makes the forces independent of the decomposition.
// Pairs are found once (a half stencil) where the grid has at least 3 cells across the slab, and both particles'
// lists get them; the lists do not depend on which way they were found. Clears gap and flight (they described the
// old lists). scratch, if given, lends its storage to the build's two counts per particle (it is grown to at
// least 2 n and its contents are lost): a caller with an idle index array saves that much peak memory.
void build_neighbor_lists(const Particles& p, const CellGrid& g, double rlist, NeighborLists& nl,
                          std::vector<std::uint32_t>* scratch = nullptr);

// Passes over the lists entry by entry, each entry's owner known without a loop per list (lists of 0, 1 and 2
// entries at random mispredict), in blocks of particles:
// list_block_end: the end i1 of the block that starts at particle i0, at most hi: the last i1 whose particles'
// entries number at most `entries`, and at least i0 + 1 (a single longer list).
inline std::size_t list_block_end(const std::uint32_t* off, std::size_t i0, std::size_t hi, std::uint32_t entries) {
  const auto end = std::upper_bound(off + i0 + 1, off + hi + 1, off[i0] + entries);
  const std::size_t i1 = static_cast<std::size_t>(end - off) - 1;
  return i1 > i0 ? i1 : i0 + 1;
}
// own[q] = the particle whose list holds entry off[i0] + q, for the entries of particles [i0, i1) (own holds at least
// off[i1] - off[i0] + 1): a mark where each list starts, in index order so that a list's owner overwrites the empty
// lists before it, then a running maximum.
inline void list_owners(const std::uint32_t* off, std::size_t i0, std::size_t i1, std::uint32_t* own) {
  const std::uint32_t qb = off[i0], m = off[i1] - qb;
  std::fill(own, own + m + 1, 0u);
  for (std::size_t i = i0; i < i1; ++i) own[off[i] - qb] = static_cast<std::uint32_t>(i);
  std::uint32_t run = static_cast<std::uint32_t>(i0);
  for (std::uint32_t q = 0; q < m; ++q) {
    run = own[q] > run ? own[q] : run;
    own[q] = run;
  }
}

}  // namespace granular
