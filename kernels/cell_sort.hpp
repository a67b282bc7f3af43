// The cell sort of one rank (no MPI): the owned particles in cell order (sort_owned_by_cell) and every local
// cell's start, ghosts included (index_cells).
#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

#include "kernels/cell_grid.hpp"
#include "kernels/neighbor_lists.hpp"
#include "kernels/particles.hpp"

namespace granular {

// Sorts the owned particles [0, nlocal) by cell (stable), permuting id, x, v, a. scratch is reused.
// accel_live = false: the accelerations are dead (about to be recomputed): a is left unpermuted and its storage
// serves as the scratch (scratch is not touched), which saves 8 bytes per particle at the rebuild's peak and the
// permutation of D arrays. a then holds garbage for the caller to overwrite.
// cell_start (optional): receives the owned cells' starts (index_cells' array, sized for every cell), so that
// index_cells need not find each owned particle's cell again.
void sort_owned_by_cell(Particles& p, const CellGrid& g, std::vector<std::uint32_t>& scratch_order,
                        std::vector<double>& scratch, bool accel_live = true,
                        std::vector<std::uint32_t>* cell_start = nullptr);

// Fills cell_start for owned (layers 1..nl, already sorted) and ghosts: ghosts [nlocal, nlocal + n_left) are
// layer 0, the rest layer nl + 1, each already in cell order (their senders sorted them the same way).
// owned_known: nl.cell_start already holds the owned cells' starts from sort_owned_by_cell (and nothing moved the
// owned particles since): only the ghosts are counted.
void index_cells(const Particles& p, const CellGrid& g, std::size_t n_left_ghosts, NeighborLists& nl,
                 bool owned_known = false);

}  // namespace granular
