#include "comm/fft_grid.hpp"

#include <algorithm>
#include <climits>
#include <cmath>
#include <cstring>
#include <string>

#include "comm/collective.hpp"
#include "kernels/boxcount.hpp"
#include "kernels/density.hpp"

namespace granular::comm {

int PlaneLayout::owner(std::int64_t plane) const {
  // the last rank whose block starts at or before plane (empty blocks are skipped by upper_bound)
  auto it = std::upper_bound(start.begin(), start.end(), plane);
  return static_cast<int>(it - start.begin()) - 1;
}

namespace {
template <class T>
void sum_planes(MPI_Comm comm, const PlaneLayout& layout, const std::vector<int>& planes, const T* data,
                std::size_t width, T* out) {
  int rank = 0, size = 1;
  check_mpi(MPI_Comm_rank(comm, &rank), "sum_planes_to_owners");
  check_mpi(MPI_Comm_size(comm, &size), "sum_planes_to_owners");
  // planes are sorted and owners are monotonic in the plane index, so each destination's planes are one
  // contiguous run of the send buffer: no packing
  std::vector<int> scount(size, 0), rcount(size, 0), sdisp(size + 1, 0), rdisp(size + 1, 0);
  for (int p : planes) scount[layout.owner(p)] += 1;
  check_mpi(MPI_Alltoall(scount.data(), 1, MPI_INT, rcount.data(), 1, MPI_INT, comm), "sum_planes_to_owners");
  for (int r = 0; r < size; ++r) {
    sdisp[r + 1] = sdisp[r] + scount[r];
    rdisp[r + 1] = rdisp[r] + rcount[r];
  }
  std::vector<int> rplanes(rdisp[size]);
  check_mpi(MPI_Alltoallv(planes.data(), scount.data(), sdisp.data(), MPI_INT, rplanes.data(), rcount.data(),
                          rdisp.data(), MPI_INT, comm),
            "sum_planes_to_owners");
  // one plane as the unit of the data exchange keeps the int counts small for any grid
  if (width * sizeof(T) > static_cast<std::size_t>(INT_MAX))
    throw IOError("sum_planes_to_owners: plane too large for MPI");
  MPI_Datatype plane_t;
  check_mpi(MPI_Type_contiguous(static_cast<int>(width * sizeof(T)), MPI_BYTE, &plane_t), "sum_planes_to_owners");
  check_mpi(MPI_Type_commit(&plane_t), "sum_planes_to_owners");
  std::vector<T> rdata(static_cast<std::size_t>(rdisp[size]) * width);
  int rc = MPI_Alltoallv(data, scount.data(), sdisp.data(), plane_t, rdata.data(), rcount.data(), rdisp.data(),
                         plane_t, comm);
  MPI_Type_free(&plane_t);
  check_mpi(rc, "sum_planes_to_owners");
  const std::int64_t first = layout.start[rank];
  const std::size_t owned = static_cast<std::size_t>(layout.start[rank + 1] - first);
  std::fill(out, out + owned * width, T{0});
  for (int i = 0; i < rdisp[size]; ++i) {  // in source-rank order: a fixed summation order
    T* dst = out + static_cast<std::size_t>(rplanes[i] - first) * width;
    const T* src = rdata.data() + static_cast<std::size_t>(i) * width;
    for (std::size_t j = 0; j < width; ++j) dst[j] += src[j];
  }
}
}  // namespace

void sum_planes_to_owners(MPI_Comm comm, const PlaneLayout& layout, const std::vector<int>& planes,
                          const double* data, std::size_t width, double* out) {
  sum_planes(comm, layout, planes, data, width, out);
}

void sum_planes_to_owners(MPI_Comm comm, const PlaneLayout& layout, const std::vector<int>& planes,
                          const fixed::int128* data, std::size_t width, fixed::int128* out) {
  sum_planes(comm, layout, planes, data, width, out);
}

namespace {
void fftw_mpi_init_once() {
  static bool done = false;
  if (!done) {
    fftw_mpi_init();
    done = true;
  }
}
}  // namespace

FftGrid::FftGrid(MPI_Comm comm, int dim, int g, bool spectrum) : dim_(dim), g_(g) {
  if (dim != 2 && dim != 3) throw InputError("analysis grid: dimension must be 2 or 3, not " + std::to_string(dim));
  if (g < 2) throw InputError("analysis.grid must be at least 2, not " + std::to_string(g));
  check_mpi(MPI_Comm_dup(comm, &comm_), "FftGrid");
  int rank = 0, size = 1;
  check_mpi(MPI_Comm_rank(comm_, &rank), "FftGrid");
  check_mpi(MPI_Comm_size(comm_, &size), "FftGrid");
  if (spectrum) {
    fftw_mpi_init_once();
    // rows: the x-planes' transforms, one plan for all of them; columns: the M = g^(d-2) (g/2 + 1) lines along x
    const ptrdiff_t n[2] = {g, static_cast<ptrdiff_t>(cols())};
    ptrdiff_t n1 = 0, c0 = 0;
    const ptrdiff_t alloc = fftw_mpi_local_size_many_transposed(2, n, 2, FFTW_MPI_DEFAULT_BLOCK,
                                                                FFTW_MPI_DEFAULT_BLOCK, comm_, &nx_, &x0_, &n1, &c0);
    ncol_ = n1;
    col0_ = c0;
    const std::size_t words = 2 * static_cast<std::size_t>(std::max<ptrdiff_t>(alloc, 1));
    buf_ = fftw_alloc_real(words);
    tbuf_ = fftw_alloc_real(words);
    row_in_ = fftw_alloc_real(plane());
    if (!buf_ || !tbuf_ || !row_in_) throw IOError("FftGrid: cannot allocate the FFT buffers");
    auto* rows = reinterpret_cast<fftw_complex*>(buf_);
    auto* lines = reinterpret_cast<fftw_complex*>(tbuf_);
    constexpr unsigned flags = FFTW_ESTIMATE | FFTW_UNALIGNED;  // one algorithm for every row and line
    row_plan_ = dim == 3 ? fftw_plan_dft_r2c_2d(g, g, row_in_, rows, flags) : fftw_plan_dft_r2c_1d(g, row_in_, rows, flags);
    line_plan_ = fftw_plan_dft_1d(g, lines, lines, FFTW_FORWARD, flags);
    transpose_ = fftw_mpi_plan_many_transpose(g, n[1], 2, FFTW_MPI_DEFAULT_BLOCK, FFTW_MPI_DEFAULT_BLOCK, buf_, tbuf_,
                                              comm_, FFTW_ESTIMATE);
    if (!row_plan_ || !line_plan_ || !transpose_) throw IOError("FftGrid: FFTW could not plan the transforms");
  } else {
    // FFTW's default block distribution, without FFTW
    ptrdiff_t block = (g + size - 1) / size;
    x0_ = std::min<ptrdiff_t>(static_cast<ptrdiff_t>(rank) * block, g);
    nx_ = std::min<ptrdiff_t>(block, g - x0_);
  }
  if (nx_ == 0) x0_ = 0;  // FFTW leaves the start of an empty slab unspecified
  std::vector<std::int64_t> all(2 * size), mine{static_cast<std::int64_t>(x0_), static_cast<std::int64_t>(nx_)};
  check_mpi(MPI_Allgather(mine.data(), 2, MPI_INT64_T, all.data(), 2, MPI_INT64_T, comm_), "FftGrid");
  layout_.start.assign(size + 1, 0);
  for (int r = 0; r < size; ++r) {
    if (all[2 * r + 1] > 0 && all[2 * r] != layout_.start[r])
      throw IOError("FftGrid: FFTW's slabs are not contiguous in rank order");
    layout_.start[r + 1] = layout_.start[r] + all[2 * r + 1];
  }
  if (layout_.start[size] != g) throw IOError("FftGrid: the slabs do not cover the grid");
}

FftGrid::~FftGrid() {
  for (fftw_plan p : {row_plan_, line_plan_, transpose_})
    if (p) fftw_destroy_plan(p);
  for (double* b : {buf_, tbuf_, row_in_})
    if (b) fftw_free(b);
  if (comm_ != MPI_COMM_NULL) MPI_Comm_free(&comm_);
}

std::vector<double> FftGrid::spectrum(const double* slab) {
  if (!row_plan_) throw InputError("FftGrid::spectrum: the grid was built without a spectrum");
  const std::size_t P = plane(), M = cols();
  auto* rows = reinterpret_cast<fftw_complex*>(buf_);
  for (std::ptrdiff_t i = 0; i < nx_; ++i) {  // each x-plane's r2c over (y, z)
    std::memcpy(row_in_, slab + static_cast<std::size_t>(i) * P, sizeof(double) * P);
    fftw_execute_dft_r2c(row_plan_, row_in_, rows + static_cast<std::size_t>(i) * M);
  }
  fftw_execute(transpose_);  // now ncol_ lines (columns col0_ ..) of g values along x each
  auto* lines = reinterpret_cast<fftw_complex*>(tbuf_);
  const int g = g_, nz = g / 2 + 1;
  const double scale = std::pow(static_cast<double>(g), -2.0 * dim_);
  std::vector<ExactAccumulator> shells(static_cast<std::size_t>(density::spectrum_shells(dim_, g)));
  for (std::ptrdiff_t c = 0; c < ncol_; ++c) {
    fftw_complex* line = lines + static_cast<std::size_t>(c) * g;
    fftw_execute_dft(line_plan_, line, line);
    const std::ptrdiff_t m = col0_ + c;  // column m = j nz + l: ky index j (3D), kz index l
    const int l = static_cast<int>(m % nz), j = static_cast<int>(m / nz);
    const double ky = dim_ == 3 ? density::wavenumber(j, g) : 0.0;
    // the last axis holds 0..g/2; all but 0 and (for even g) g/2 stand for a conjugate pair
    const double mult = (l == 0 || 2 * l == g) ? 1.0 : 2.0;
    for (int i = 0; i < g; ++i) {
      const double kx = density::wavenumber(i, g);
      const double kmag = std::sqrt(kx * kx + ky * ky + static_cast<double>(l) * l);
      const double p = line[i][0] * line[i][0] + line[i][1] * line[i][1];
      shells[static_cast<std::size_t>(density::shell_of(kmag))].add(mult * scale * p);
    }
  }
  std::vector<double> E(shells.size());
  for (std::size_t K = 0; K < E.size(); ++K) E[K] = shells[K].global(comm_);
  return E;
}

std::vector<std::int64_t> FftGrid::box_counts(const std::uint8_t* occupied, const std::vector<int>& sizes) const {
  int rank = 0, size = 1;
  check_mpi(MPI_Comm_rank(comm_, &rank), "box_counts");
  check_mpi(MPI_Comm_size(comm_, &size), "box_counts");
  std::vector<std::int64_t> local(sizes.size(), 0), total(sizes.size(), 0);
  std::vector<double> coarse, owned;
  std::vector<int> planes;
  for (std::size_t j = 0; j < sizes.size(); ++j) {
    const int s = sizes[j];
    if (s == 1) {
      for (std::size_t i = 0; i < local_cells(); ++i) local[j] += occupied[i] != 0;
      continue;
    }
    // a box plane X belongs to the rank that owns its first fine plane X s; boxes straddling a slab boundary are
    // completed by summing the partial box planes onto that owner
    const int cg = boxcount::boxes_per_axis(g_, s);
    const std::size_t cplane = static_cast<std::size_t>(cg) * (dim_ == 3 ? cg : 1);
    PlaneLayout cl;
    cl.start.resize(size + 1);
    for (int r = 0; r <= size; ++r) cl.start[r] = (layout_.start[r] + s - 1) / s;
    planes.clear();
    if (nx_ > 0)
      for (std::ptrdiff_t X = x0_ / s; X <= (x0_ + nx_ - 1) / s; ++X) planes.push_back(static_cast<int>(X));
    coarse.assign(planes.size() * cplane, 0.0);
    if (nx_ > 0) boxcount::coarsen(dim_, g_, s, x0_, nx_, occupied, coarse.data());
    owned.resize(static_cast<std::size_t>(cl.start[rank + 1] - cl.start[rank]) * cplane);
    sum_planes_to_owners(comm_, cl, planes, coarse.data(), cplane, owned.data());
    for (double b : owned) local[j] += b > 0;
  }
  check_mpi(MPI_Allreduce(local.data(), total.data(), static_cast<int>(local.size()), MPI_INT64_T, MPI_SUM, comm_),
            "box_counts");
  return total;
}

}  // namespace granular::comm
