// A g^d density grid distributed over ranks in slabs of x-planes, FFTW-MPI's layout, and the collective operations
// the analysis needs on it: summing partial planes onto their owners, the r2c power spectrum, box counting.
//
// Why partial planes: the particles of a rank may lie anywhere (the engine's particle slabs need not match FFTW's
// slabs, and need not even be slabs), so each rank bins its particles into just the x-planes they touch and
// sum_planes_to_owners() moves those planes to the ranks that own them in one MPI_Alltoallv. With slab-decomposed
// particles a rank sends about its own slab (plus a plane for cloud-in-cell) and the full grid is never formed on
// one rank; a rank whose particles are spread everywhere holds the planes it touches, which is then the whole grid.
#pragma once
#include <fftw3-mpi.h>
#include <mpi.h>

#include <cstddef>
#include <cstdint>
#include <vector>

#include "kernels/fixed_point.hpp"

namespace granular::comm {

// Contiguous blocks of planes in rank order: rank r owns planes [start[r], start[r + 1]).
struct PlaneLayout {
  std::vector<std::int64_t> start;  // size ranks + 1
  int owner(std::int64_t plane) const;
};

// Sums partial planes onto their owners: each rank passes the planes it has contributions for (sorted, unique,
// global indices) and their data (planes.size() * width doubles, plane after plane); out receives the owned block
// ((start[rank + 1] - start[rank]) * width doubles, overwritten). Contributions are added in rank order, so the
// result depends on the decomposition only through floating-point rounding (not at all for integer-valued data).
void sum_planes_to_owners(MPI_Comm comm, const PlaneLayout& layout, const std::vector<int>& planes,
                          const double* data, std::size_t width, double* out);
// The same for fixed-point data (kernels/fixed_point.hpp): integer sums, independent of the decomposition.
void sum_planes_to_owners(MPI_Comm comm, const PlaneLayout& layout, const std::vector<int>& planes,
                          const fixed::int128* data, std::size_t width, fixed::int128* out);

class FftGrid {
 public:
  // Collective. The slab layout is FFTW-MPI's (fftw_mpi_local_size_*); the r2c plan and its buffer exist only with
  // spectrum = true. Calls fftw_mpi_init() the first time one is needed.
  FftGrid(MPI_Comm comm, int dim, int g, bool spectrum);
  ~FftGrid();
  FftGrid(const FftGrid&) = delete;
  FftGrid& operator=(const FftGrid&) = delete;

  int dim() const { return dim_; }
  int g() const { return g_; }
  std::ptrdiff_t x0() const { return x0_; }  // first owned x-plane
  std::ptrdiff_t nx() const { return nx_; }  // owned x-planes (may be 0)
  std::size_t plane() const { return dim_ == 3 ? static_cast<std::size_t>(g_) * g_ : static_cast<std::size_t>(g_); }
  std::size_t local_cells() const { return static_cast<std::size_t>(nx_) * plane(); }
  const PlaneLayout& layout() const { return layout_; }
  MPI_Comm comm() const { return comm_; }

  // Collective: E(K) = g^(-2d) sum over the shell K of |f_hat(k)|^2 (kernels/density.hpp shells) for the field f
  // whose owned slab is `slab` (local_cells() values), so that sum_K E(K) = <f^2> (Parseval). Same on all ranks.
  std::vector<double> spectrum(const double* slab);

  // Collective: the number of boxes of each side (in cells) that hold an occupied cell of the distributed
  // occupancy slab (local_cells() bytes, nonzero = occupied). Same on all ranks.
  std::vector<std::int64_t> box_counts(const std::uint8_t* occupied, const std::vector<int>& sizes) const;

 private:
  MPI_Comm comm_ = MPI_COMM_NULL;  // private duplicate
  int dim_, g_;
  std::ptrdiff_t x0_ = 0, nx_ = 0;
  PlaneLayout layout_;
  // The spectrum's transform, row by column: each owned x-plane's r2c (one plan for all), FFTW-MPI's transpose,
  // then the 1D transform of each line along x (one plan for all). Every mode is computed by the same operations
  // on any rank count, and the shells are summed in fixed point: the spectrum has the same bits on any
  // decomposition (FFTW-MPI's own r2c picks its algorithm by the process count).
  std::size_t cols() const { return (dim_ == 3 ? static_cast<std::size_t>(g_) : 1) * static_cast<std::size_t>(g_ / 2 + 1); }
  std::ptrdiff_t ncol_ = 0, col0_ = 0;  // this rank's lines after the transpose
  double* buf_ = nullptr;   // the planes' transforms: nx_ rows of cols() complex values
  double* tbuf_ = nullptr;  // transposed: ncol_ lines of g complex values
  double* row_in_ = nullptr;
  fftw_plan row_plan_ = nullptr, line_plan_ = nullptr, transpose_ = nullptr;
};

}  // namespace granular::comm
