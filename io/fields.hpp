// fields.h5: the analysis grids per analysis time, written collectively with parallel HDF5, and fields.xdmf beside
// it so that ParaView (Xdmf3 reader) opens the density grids as a time series.
//
// Layout (readable with h5py, no knowledge of the code needed):
//   /frames/NNNNNN            group per frame, NNNNNN = 0, 1, ... in order of writing; attributes t (float64),
//                             step (int64)
//   /frames/NNNNNN/density    float32 g x g x g (2D: g x g) grid of rho / rho_m, indexed [ix][iy][iz] (x slowest)
//   /frames/NNNNNN/fractal_density  float32 g_f^d grid of rho / rho_m on the box counting's own grid, only when
//                             it is not the density grid (then the box counting used `density`)
//   /frames/NNNNNN/pdf_edges, pdf, spectrum_k, spectrum   float64 vectors; a vector that was not measured (empty)
//                             is not written
//   /                         attributes dimension, grid, box, and fractal_grid (g_f) when fractal_density is written
// fields_fractal.xdmf (beside fields.xdmf, only with fractal_density) shows that grid in ParaView.
// The file is closed after every frame, so it is complete and readable while a run goes on.
// XDMF reads the first index as the slowest axis, so ParaView shows the density's x along its z axis (and z along
// x): the box is a cube with equal spacings, so this relabels axes and changes no picture's content.
#pragma once
#include <mpi.h>

#include <cstdint>
#include <string>
#include <vector>

namespace granular::io {

class FieldsWriter {
 public:
  // Collective. Creates path (replacing an existing file) or, with append (a restart), opens the existing file and
  // continues after its last frame (creating it if there is none). All errors are IOError, raised on every rank.
  // fractal_g > 0: the frames also hold fractal_density on a fractal_g^d grid.
  FieldsWriter(MPI_Comm comm, std::string path, int dim, int g, double L, bool append = false, int fractal_g = 0);
  FieldsWriter(const FieldsWriter&) = delete;
  FieldsWriter& operator=(const FieldsWriter&) = delete;
  ~FieldsWriter();

  // Collective. Appends one frame: each rank passes its slab of the density grid, nx x-planes from plane x0
  // (nx may be 0); t, step and the vectors are taken from rank 0. With a fractal grid, fslab is this rank's slab of
  // it, nxf x-planes from xf0. Rewrites the XDMF file(s) (rank 0).
  void write(double t, std::int64_t step, const float* slab, std::int64_t x0, std::int64_t nx,
             const std::vector<double>& pdf_edges, const std::vector<double>& pdf,
             const std::vector<double>& spectrum_k, const std::vector<double>& spectrum,
             const float* fslab = nullptr, std::int64_t xf0 = 0, std::int64_t nxf = 0);

  int frames() const { return static_cast<int>(times_.size()); }
  const std::string& path() const { return path_; }
  const std::string& xdmf_path() const { return xdmf_; }
  const std::string& fractal_xdmf_path() const { return fxdmf_; }

 private:
  void write_xdmf(const std::string& path, const char* dataset, int g) const;
  MPI_Comm comm_ = MPI_COMM_NULL;
  std::string path_, xdmf_, fxdmf_;
  int dim_, g_, fg_ = 0;
  double L_;
  std::vector<double> times_;  // of the frames in the file, for the XDMF collection
};

}  // namespace granular::io
