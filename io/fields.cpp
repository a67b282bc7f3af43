#include "io/fields.hpp"

#include <hdf5.h>

#include <filesystem>
#include <fstream>
#include <optional>

#include <fmt/format.h>

#include "comm/collective.hpp"
#include "kernels/errors.hpp"

namespace granular::io {

namespace {

// Owns an HDF5 identifier: closed on scope exit, so an error thrown half-way leaks nothing.
struct H5Id {
  hid_t id = H5I_INVALID_HID;
  herr_t (*close)(hid_t) = nullptr;
  H5Id() = default;
  H5Id(hid_t i, herr_t (*c)(hid_t)) : id(i), close(c) {}
  H5Id(const H5Id&) = delete;
  H5Id& operator=(const H5Id&) = delete;
  ~H5Id() {
    if (id >= 0 && close) close(id);
  }
  operator hid_t() const { return id; }
};

struct Checker {
  const std::string& path;
  hid_t operator()(hid_t id, const char* what) const {
    if (id < 0) throw IOError(fmt::format("{}: HDF5 failed to {}", path, what));
    return id;
  }
  void ok(herr_t rc, const char* what) const {
    if (rc < 0) throw IOError(fmt::format("{}: HDF5 failed to {}", path, what));
  }
};

std::string frame_name(int i) { return fmt::format("/frames/{:06d}", i); }

hid_t open_file(MPI_Comm comm, const std::string& path, bool create) {
  Checker ck{path};
  H5Id fapl(ck(H5Pcreate(H5P_FILE_ACCESS), "create a file access list"), H5Pclose);
  ck.ok(H5Pset_fapl_mpio(fapl, comm, MPI_INFO_NULL), "select the MPI-IO driver");
  hid_t f = create ? H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl)
                   : H5Fopen(path.c_str(), H5F_ACC_RDWR, fapl);
  return ck(f, create ? "create the file" : "open the file");
}

void write_attr(const Checker& ck, hid_t obj, const char* name, hid_t type, const void* value) {
  H5Id space(ck(H5Screate(H5S_SCALAR), "create a scalar dataspace"), H5Sclose);
  H5Id a(ck(H5Acreate2(obj, name, type, space, H5P_DEFAULT, H5P_DEFAULT), "create an attribute"), H5Aclose);
  ck.ok(H5Awrite(a, type, value), "write an attribute");
}

// Collective: a float64 vector written by rank 0 (the other ranks select nothing).
void write_vector(const Checker& ck, hid_t group, const char* name, const std::vector<double>& v, hsize_t n, int rank,
                  hid_t dxpl) {
  if (n == 0) return;
  H5Id fspace(ck(H5Screate_simple(1, &n, nullptr), "create a dataspace"), H5Sclose);
  H5Id ds(ck(H5Dcreate2(group, name, H5T_IEEE_F64LE, fspace, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
             "create a dataset"),
          H5Dclose);
  H5Id mspace(ck(H5Screate_simple(1, &n, nullptr), "create a dataspace"), H5Sclose);
  if (rank != 0) {
    ck.ok(H5Sselect_none(fspace), "select");
    ck.ok(H5Sselect_none(mspace), "select");
  }
  ck.ok(H5Dwrite(ds, H5T_NATIVE_DOUBLE, mspace, fspace, dxpl, rank == 0 ? v.data() : nullptr), "write a vector");
}

// Runs f on every rank and raises its error, if any rank had one, on all of them.
template <class F>
void collectively(MPI_Comm comm, F&& f) {
  std::optional<Error> err;
  try {
    f();
  } catch (const Error& e) {
    err = e;
  }
  try {
    comm::agree(comm, err ? &*err : nullptr);
  } catch (const Error& e) {
    if (e.code == kExitIO) throw IOError(e.what());  // keep the type callers catch
    throw;
  }
}

}  // namespace

FieldsWriter::FieldsWriter(MPI_Comm comm, std::string path, int dim, int g, double L, bool append, int fractal_g)
    : path_(std::move(path)), dim_(dim), g_(g), fg_(fractal_g), L_(L) {
  comm::check_mpi(MPI_Comm_dup(comm, &comm_), "FieldsWriter");
  auto dot = path_.rfind('.');
  auto slash = path_.rfind('/');
  const std::string stem =
      dot != std::string::npos && (slash == std::string::npos || dot > slash) ? path_.substr(0, dot) : path_;
  xdmf_ = stem + ".xdmf";
  if (fg_ > 0) fxdmf_ = stem + "_fractal.xdmf";
  // a restart into a new output folder has nothing to append to: start the file there
  int exists = 0, rank = 0;
  comm::check_mpi(MPI_Comm_rank(comm_, &rank), "FieldsWriter");
  if (rank == 0) exists = std::filesystem::exists(path_) ? 1 : 0;
  comm::check_mpi(MPI_Bcast(&exists, 1, MPI_INT, 0, comm_), "FieldsWriter");
  append = append && exists;
  collectively(comm_, [&] {
    Checker ck{path_};
    H5Id file(open_file(comm_, path_, !append), H5Fclose);
    if (!append) {
      H5Id frames(ck(H5Gcreate2(file, "/frames", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), "create /frames"),
                  H5Gclose);
      write_attr(ck, file, "dimension", H5T_NATIVE_INT, &dim_);
      write_attr(ck, file, "grid", H5T_NATIVE_INT, &g_);
      write_attr(ck, file, "box", H5T_NATIVE_DOUBLE, &L_);
      if (fg_ > 0) write_attr(ck, file, "fractal_grid", H5T_NATIVE_INT, &fg_);
      return;
    }
    H5Id frames(ck(H5Gopen2(file, "/frames", H5P_DEFAULT), "open /frames"), H5Gclose);
    H5G_info_t info;
    ck.ok(H5Gget_info(frames, &info), "count the frames");
    for (hsize_t i = 0; i < info.nlinks; ++i) {
      double t = 0;
      H5Id a(ck(H5Aopen_by_name(file, frame_name(static_cast<int>(i)).c_str(), "t", H5P_DEFAULT, H5P_DEFAULT),
                "open a frame's t"),
             H5Aclose);
      ck.ok(H5Aread(a, H5T_NATIVE_DOUBLE, &t), "read a frame's t");
      times_.push_back(t);
    }
  });
}

FieldsWriter::~FieldsWriter() {
  if (comm_ != MPI_COMM_NULL) MPI_Comm_free(&comm_);
}

void FieldsWriter::write(double t, std::int64_t step, const float* slab, std::int64_t x0, std::int64_t nx,
                         const std::vector<double>& pdf_edges, const std::vector<double>& pdf,
                         const std::vector<double>& spectrum_k, const std::vector<double>& spectrum,
                         const float* fslab, std::int64_t xf0, std::int64_t nxf) {
  int rank = 0;
  comm::check_mpi(MPI_Comm_rank(comm_, &rank), "FieldsWriter::write");
  // rank 0's scalars and vector lengths, so every rank makes the same collective HDF5 calls
  double tt = t;
  std::int64_t meta[5] = {step, static_cast<std::int64_t>(pdf_edges.size()), static_cast<std::int64_t>(pdf.size()),
                          static_cast<std::int64_t>(spectrum_k.size()), static_cast<std::int64_t>(spectrum.size())};
  comm::check_mpi(MPI_Bcast(&tt, 1, MPI_DOUBLE, 0, comm_), "FieldsWriter::write");
  comm::check_mpi(MPI_Bcast(meta, 5, MPI_INT64_T, 0, comm_), "FieldsWriter::write");
  const int index = frames();
  collectively(comm_, [&] {
    Checker ck{path_};
    H5Id file(open_file(comm_, path_, false), H5Fclose);
    const std::string name = frame_name(index);
    H5Id group(ck(H5Gcreate2(file, name.c_str(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), "create a frame group"),
               H5Gclose);
    write_attr(ck, group, "t", H5T_NATIVE_DOUBLE, &tt);
    write_attr(ck, group, "step", H5T_NATIVE_INT64, &meta[0]);
    H5Id dxpl(ck(H5Pcreate(H5P_DATASET_XFER), "create a transfer list"), H5Pclose);
    ck.ok(H5Pset_dxpl_mpio(dxpl, H5FD_MPIO_COLLECTIVE), "select collective transfers");

    auto write_grid = [&](const char* name, int g, const float* data, std::int64_t xs, std::int64_t n) {
      const int rnk = dim_;
      hsize_t dims[3] = {static_cast<hsize_t>(g), static_cast<hsize_t>(g), static_cast<hsize_t>(g)};
      H5Id fspace(ck(H5Screate_simple(rnk, dims, nullptr), "create the density dataspace"), H5Sclose);
      H5Id ds(ck(H5Dcreate2(group, name, H5T_IEEE_F32LE, fspace, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
                 "create the density dataset"),
              H5Dclose);
      hsize_t start[3] = {static_cast<hsize_t>(xs), 0, 0};
      hsize_t count[3] = {static_cast<hsize_t>(n), static_cast<hsize_t>(g), static_cast<hsize_t>(g)};
      hsize_t one = 1;
      H5Id mspace(ck(n > 0 ? H5Screate_simple(rnk, count, nullptr) : H5Screate_simple(1, &one, nullptr),
                     "create the density memory space"),
                  H5Sclose);
      if (n > 0) {
        ck.ok(H5Sselect_hyperslab(fspace, H5S_SELECT_SET, start, nullptr, count, nullptr), "select the slab");
      } else {
        ck.ok(H5Sselect_none(fspace), "select");
        ck.ok(H5Sselect_none(mspace), "select");
      }
      static const float dummy = 0;
      ck.ok(H5Dwrite(ds, H5T_NATIVE_FLOAT, mspace, fspace, dxpl, n > 0 ? data : &dummy), "write the density");
    };
    write_grid("density", g_, slab, x0, nx);
    if (fg_ > 0) write_grid("fractal_density", fg_, fslab, xf0, nxf);

    write_vector(ck, group, "pdf_edges", pdf_edges, static_cast<hsize_t>(meta[1]), rank, dxpl);
    write_vector(ck, group, "pdf", pdf, static_cast<hsize_t>(meta[2]), rank, dxpl);
    write_vector(ck, group, "spectrum_k", spectrum_k, static_cast<hsize_t>(meta[3]), rank, dxpl);
    write_vector(ck, group, "spectrum", spectrum, static_cast<hsize_t>(meta[4]), rank, dxpl);
  });
  times_.push_back(tt);
  collectively(comm_, [&] {
    if (rank == 0) write_xdmf(xdmf_, "density", g_);
    if (rank == 0 && fg_ > 0) write_xdmf(fxdmf_, "fractal_density", fg_);
  });
}

void FieldsWriter::write_xdmf(const std::string& xdmf, const char* dataset, int g) const {
  // the HDF5 file is named relative to the XDMF file, so the output folder can be moved
  auto slash = path_.rfind('/');
  const std::string h5name = slash == std::string::npos ? path_ : path_.substr(slash + 1);
  const double h = L_ / g;
  const int n = g + 1;
  std::string cells = dim_ == 3 ? fmt::format("{0} {0} {0}", g) : fmt::format("{0} {0}", g);
  std::string nodes = dim_ == 3 ? fmt::format("{0} {0} {0}", n) : fmt::format("{0} {0}", n);
  std::string zero = dim_ == 3 ? "0 0 0" : "0 0";
  std::string step = dim_ == 3 ? fmt::format("{0} {0} {0}", h) : fmt::format("{0} {0}", h);
  std::string out;
  out += "<?xml version=\"1.0\" ?>\n<Xdmf Version=\"3.0\">\n <Domain>\n";
  out += "  <Grid Name=\"frames\" GridType=\"Collection\" CollectionType=\"Temporal\">\n";
  for (std::size_t i = 0; i < times_.size(); ++i) {
    out += fmt::format("   <Grid Name=\"{:06d}\" GridType=\"Uniform\">\n", i);
    out += fmt::format("    <Time Value=\"{:.17g}\"/>\n", times_[i]);
    out += fmt::format("    <Topology TopologyType=\"{}DCoRectMesh\" Dimensions=\"{}\"/>\n", dim_, nodes);
    out += fmt::format("    <Geometry GeometryType=\"{}\">\n", dim_ == 3 ? "ORIGIN_DXDYDZ" : "ORIGIN_DXDY");
    out += fmt::format("     <DataItem Dimensions=\"{}\" Format=\"XML\">{}</DataItem>\n", dim_, zero);
    out += fmt::format("     <DataItem Dimensions=\"{}\" Format=\"XML\">{}</DataItem>\n", dim_, step);
    out += "    </Geometry>\n";
    out += fmt::format("    <Attribute Name=\"{}\" AttributeType=\"Scalar\" Center=\"Cell\">\n", dataset);
    out += fmt::format(
        "     <DataItem Dimensions=\"{}\" NumberType=\"Float\" Precision=\"4\" Format=\"HDF\">{}:{}/{}"
        "</DataItem>\n",
        cells, h5name, frame_name(static_cast<int>(i)), dataset);
    out += "    </Attribute>\n   </Grid>\n";
  }
  out += "  </Grid>\n </Domain>\n</Xdmf>\n";
  std::ofstream f(xdmf, std::ios::trunc);
  f << out;
  f.close();
  if (!f) throw IOError(xdmf + ": cannot write the XDMF file");
}

}  // namespace granular::io
