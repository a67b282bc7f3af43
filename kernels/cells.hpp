// One header for the cell kernels of one rank (no MPI): cell grid, cell sort, neighbour lists, activity pass.
#pragma once
#include "kernels/activity.hpp"
#include "kernels/cell_grid.hpp"
#include "kernels/cell_sort.hpp"
#include "kernels/neighbor_lists.hpp"
