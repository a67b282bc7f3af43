#include "io/initial_state.hpp"

#include <hdf5.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <memory>
#include <sstream>
#include <vector>

#include "comm/collective.hpp"
#include "kernels/errors.hpp"
#include "io/values.hpp"

namespace granular {

namespace {

// Shortest round-tripping text of a double, for messages.
std::string num(double x) {
  char b[40];
  for (int prec = 6; prec <= 17; ++prec) {
    std::snprintf(b, sizeof b, "%.*g", prec, x);
    if (std::strtod(b, nullptr) == x || std::isnan(x)) break;
  }
  return b;
}

struct Fail {
  std::string prefix;  // "initial.from PATH: "
  [[noreturn]] void operator()(const std::string& what) const { throw InputError(prefix + what); }
};

Fail failer(const std::string& path) { return Fail{"initial.from " + path + ": "}; }

bool is_hdf5(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) failer(path)("cannot open the file");
  char sig[8] = {};
  in.read(sig, 8);
  return in.gcount() == 8 && std::memcmp(sig, "\211HDF\r\n\032\n", 8) == 0;
}

// ---- HDF5 -------------------------------------------------------------------------------------------------

// HDF5's own error printing off for the scope: the file's problems are reported as one InputError line.
struct Quiet {
  H5E_auto2_t f = nullptr;
  void* d = nullptr;
  Quiet() {
    H5Eget_auto2(H5E_DEFAULT, &f, &d);
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  }
  ~Quiet() { H5Eset_auto2(H5E_DEFAULT, f, d); }
};

struct H {  // an hid_t closed on scope exit
  hid_t id;
  herr_t (*close)(hid_t);
  H(hid_t i, herr_t (*c)(hid_t)) : id(i), close(c) {}
  H(const H&) = delete;
  H& operator=(const H&) = delete;
  ~H() {
    if (id >= 0) close(id);
  }
};

struct Hdf5File {
  Fail fail;
  std::unique_ptr<H> file;
  explicit Hdf5File(const std::string& path) : fail(failer(path)) {
    file = std::make_unique<H>(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
    if (file->id < 0) fail("cannot open it as HDF5");
  }
  bool has(const char* obj) const {
    return H5Lexists(file->id, "/particles", H5P_DEFAULT) > 0 && H5Lexists(file->id, obj, H5P_DEFAULT) > 0;
  }
  // Opens a dataset of class cls and returns its dims (rank 1 or 2); the shape is checked by the caller.
  std::unique_ptr<H> open(const char* name, H5T_class_t cls, std::vector<hsize_t>& dims) const {
    if (!has(name)) fail(std::string("missing dataset ") + name);
    auto ds = std::make_unique<H>(H5Dopen2(file->id, name, H5P_DEFAULT), H5Dclose);
    if (ds->id < 0) fail(std::string("cannot open dataset ") + name);
    H ty(H5Dget_type(ds->id), H5Tclose);
    if (H5Tget_class(ty.id) != cls)
      fail(std::string(name) + " has the wrong type (expected " + (cls == H5T_FLOAT ? "float64" : "uint64") +
           ")");
    H sp(H5Dget_space(ds->id), H5Sclose);
    const int nd = H5Sget_simple_extent_ndims(sp.id);
    dims.assign(static_cast<std::size_t>(std::max(nd, 0)), 0);
    if (nd > 0) H5Sget_simple_extent_dims(sp.id, dims.data(), nullptr);
    return ds;
  }
  std::string shape(const std::vector<hsize_t>& dims) const {
    std::string s = "(";
    for (std::size_t k = 0; k < dims.size(); ++k) s += (k ? " x " : "") + std::to_string(dims[k]);
    return s + ")";
  }
  // An optional scalar float attribute of the root; NaN when absent.
  double attr(const char* name, bool required) const {
    const htri_t ex = H5Aexists(file->id, name);
    if (ex <= 0) {
      if (required) fail(std::string("missing root attribute '") + name + "'");
      return NAN;
    }
    H at(H5Aopen(file->id, name, H5P_DEFAULT), H5Aclose);
    H ty(H5Aget_type(at.id), H5Tclose);
    H sp(H5Aget_space(at.id), H5Sclose);
    const H5T_class_t c = H5Tget_class(ty.id);
    if ((c != H5T_FLOAT && c != H5T_INTEGER) || H5Sget_simple_extent_npoints(sp.id) != 1)
      fail(std::string("root attribute '") + name + "' is not a number");
    double v = 0;
    if (H5Aread(at.id, H5T_NATIVE_DOUBLE, &v) < 0)
      fail(std::string("cannot read root attribute '") + name + "'");
    return v;
  }
  // Rows [r0, r0 + n) of a rank-1 or rank-2 dataset, converted to mem_type.
  void rows(hid_t ds, hid_t mem_type, hsize_t r0, hsize_t n, hsize_t cols, void* buf,
            const char* name) const {
    H fs(H5Dget_space(ds), H5Sclose);
    const int nd = cols == 0 ? 1 : 2;
    hsize_t start[2] = {r0, 0}, count[2] = {n, cols};
    H ms(H5Screate_simple(nd, count, nullptr), H5Sclose);
    if (n > 0 && H5Sselect_hyperslab(fs.id, H5S_SELECT_SET, start, nullptr, count, nullptr) < 0)
      fail(std::string("cannot select rows of ") + name);
    if (n == 0) {
      H5Sselect_none(fs.id);
      H5Sselect_none(ms.id);
    }
    if (H5Dread(ds, mem_type, ms.id, fs.id, H5P_DEFAULT, buf) < 0) fail(std::string("cannot read ") + name);
  }
};

InitialStateHeader probe_hdf5(const std::string& path, int dim) {
  Quiet q;
  Hdf5File f(path);
  InitialStateHeader h;
  h.format = "HDF5";
  std::vector<hsize_t> dx, dv;
  f.open("/particles/position", H5T_FLOAT, dx);
  if (dx.size() != 2 || dx[1] != static_cast<hsize_t>(dim) || dx[0] == 0)
    f.fail("/particles/position has shape " + f.shape(dx) + ", expected (N x " + std::to_string(dim) +
           ") with N >= 1 for system.dimension = " + std::to_string(dim));
  h.particles = static_cast<std::int64_t>(dx[0]);
  f.open("/particles/velocity", H5T_FLOAT, dv);
  if (dv.size() != 2 || dv[1] != static_cast<hsize_t>(dim) || dv[0] != dx[0])
    f.fail("/particles/velocity has shape " + f.shape(dv) + ", expected (" + std::to_string(dx[0]) + " x " +
           std::to_string(dim) + ") as /particles/position");
  if (f.has("/particles/id")) {
    std::vector<hsize_t> di;
    f.open("/particles/id", H5T_INTEGER, di);
    if (di.size() != 1 || di[0] != dx[0])
      f.fail("/particles/id has shape " + f.shape(di) + ", expected (" + std::to_string(dx[0]) + ")");
  }
  h.box = f.attr("box", true);
  if (!(std::isfinite(h.box) && h.box > 0))
    f.fail("root attribute 'box' = " + num(h.box) + " is not a positive length");
  const double r = f.attr("radius", false);
  if (!std::isnan(r)) h.radius = r;
  return h;
}

// Streams the whole id column (in chunks: 8 bytes per particle read, a chunk held) and checks that this
// rank's id block [lo, hi) appears exactly once and no id lies outside [0, N).
void check_hdf5_ids(const Hdf5File& f, hid_t ds, std::int64_t N, std::int64_t lo, std::int64_t hi) {
  std::vector<char> seen(static_cast<std::size_t>(hi - lo), 0);
  std::vector<std::int64_t> first_row(static_cast<std::size_t>(hi - lo), -1);
  constexpr std::int64_t kChunk = 1 << 20;
  std::vector<std::uint64_t> buf;
  for (std::int64_t r0 = 0; r0 < N; r0 += kChunk) {
    const std::int64_t n = std::min(kChunk, N - r0);
    buf.resize(static_cast<std::size_t>(n));
    f.rows(ds, H5T_NATIVE_UINT64, static_cast<hsize_t>(r0), static_cast<hsize_t>(n), 0, buf.data(),
           "/particles/id");
    for (std::int64_t q = 0; q < n; ++q) {
      const std::uint64_t id = buf[static_cast<std::size_t>(q)];
      if (id >= static_cast<std::uint64_t>(N))
        f.fail("/particles/id[" + std::to_string(r0 + q) + "] = " + std::to_string(id) + " is outside 0.." +
               std::to_string(N - 1) + " (the ids must be a permutation of 0..N-1)");
      const std::int64_t i = static_cast<std::int64_t>(id);
      if (i < lo || i >= hi) continue;
      const auto s = static_cast<std::size_t>(i - lo);
      if (seen[s])
        f.fail("/particles/id holds id " + std::to_string(id) + " twice (rows " +
               std::to_string(first_row[s]) + " and " + std::to_string(r0 + q) + ")");
      seen[s] = 1;
      first_row[s] = r0 + q;
    }
  }
  for (std::int64_t i = lo; i < hi; ++i)
    if (!seen[static_cast<std::size_t>(i - lo)])
      f.fail("/particles/id lacks id " + std::to_string(i) + " (the ids must be a permutation of 0..N-1)");
}

// A position or velocity component: finite, and a position inside [0, L) (io/values.hpp).
void check_value(const Fail& fail, std::uint64_t id, const std::string& where, const char* field, int k,
                 double x, double L, bool position) {
  const std::string what = value_problem(field, k, x, L, position);
  if (!what.empty()) fail("particle " + std::to_string(id) + where + ": " + what);
}

void read_hdf5(const std::string& path, int dim, const InitialStateHeader& head, std::int64_t lo,
               std::int64_t hi, Particles& p) {
  Quiet q;
  Hdf5File f(path);
  const std::int64_t N = head.particles;
  const std::size_t n = static_cast<std::size_t>(hi - lo);
  std::vector<hsize_t> dims;
  auto dx = f.open("/particles/position", H5T_FLOAT, dims);
  auto dv = f.open("/particles/velocity", H5T_FLOAT, dims);
  std::vector<double> x(n * static_cast<std::size_t>(dim)), v(x.size());
  std::vector<std::uint64_t> ids(n);
  f.rows(dx->id, H5T_NATIVE_DOUBLE, static_cast<hsize_t>(lo), n, static_cast<hsize_t>(dim), x.data(),
         "/particles/position");
  f.rows(dv->id, H5T_NATIVE_DOUBLE, static_cast<hsize_t>(lo), n, static_cast<hsize_t>(dim), v.data(),
         "/particles/velocity");
  if (f.has("/particles/id")) {
    auto di = f.open("/particles/id", H5T_INTEGER, dims);
    check_hdf5_ids(f, di->id, N, lo, hi);
    f.rows(di->id, H5T_NATIVE_UINT64, static_cast<hsize_t>(lo), n, 0, ids.data(), "/particles/id");
  } else {
    for (std::size_t i = 0; i < n; ++i) ids[i] = static_cast<std::uint64_t>(lo) + i;
  }
  p.reserve_total(n);
  p.nlocal = n;
  p.nghost = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const std::string where = " (row " + std::to_string(lo + static_cast<std::int64_t>(i)) + ")";
    for (int k = 0; k < dim; ++k) {
      const double xv = x[i * static_cast<std::size_t>(dim) + static_cast<std::size_t>(k)];
      const double vv = v[i * static_cast<std::size_t>(dim) + static_cast<std::size_t>(k)];
      check_value(f.fail, ids[i], where, "/particles/position", k, xv, head.box, true);
      check_value(f.fail, ids[i], where, "/particles/velocity", k, vv, head.box, false);
      p.x[static_cast<std::size_t>(k)][i] = xv;
      p.v[static_cast<std::size_t>(k)][i] = vv;
      p.a[static_cast<std::size_t>(k)][i] = 0.0;
    }
    p.id[i] = ids[i];
  }
}

// ---- LAMMPS data file -------------------------------------------------------------------------------------

// One line split at blanks, the comment (after '#') apart.
struct Line {
  std::vector<std::string> tok;
  std::string comment;
};

Line split(const std::string& s) {
  Line l;
  const auto hash = s.find('#');
  if (hash != std::string::npos) {
    std::istringstream c(s.substr(hash + 1));
    c >> l.comment;
  }
  std::istringstream in(s.substr(0, hash));
  for (std::string t; in >> t;) l.tok.push_back(t);
  return l;
}

bool to_double(const std::string& t, double& x) {
  char* end = nullptr;
  x = std::strtod(t.c_str(), &end);
  return !t.empty() && end == t.c_str() + t.size();
}
bool to_int(const std::string& t, std::int64_t& x) {
  char* end = nullptr;
  errno = 0;
  x = std::strtoll(t.c_str(), &end, 10);
  return !t.empty() && errno == 0 && end == t.c_str() + t.size();
}

// A section keyword line (Atoms, Velocities, Masses, ...) starts with a letter; header and data lines with a
// number.
bool is_section(const Line& l) {
  return !l.tok.empty() && std::isalpha(static_cast<unsigned char>(l.tok[0][0]));
}

struct LammpsHeader {
  std::int64_t atoms = -1;
  double lo[3] = {NAN, NAN, NAN}, hi[3] = {NAN, NAN, NAN};
  bool triclinic = false;
};

// The header: the lines after the title up to the first section keyword. Returns false at a line that is not
// a header line (not a LAMMPS data file), leaving `in` after the header otherwise.
bool parse_header(std::istream& in, LammpsHeader& h, std::string& first_section) {
  std::string s;
  if (!std::getline(in, s)) return false;  // the title line
  while (std::getline(in, s)) {
    const Line l = split(s);
    if (l.tok.empty()) continue;
    if (is_section(l)) {
      first_section = s;
      return true;
    }
    const std::size_t n = l.tok.size();
    std::int64_t count = 0;
    double a = 0, b = 0;
    if (n == 2 && l.tok[1] == "atoms" && to_int(l.tok[0], count)) {
      h.atoms = count;
    } else if (n == 4 && to_double(l.tok[0], a) && to_double(l.tok[1], b) && l.tok[2].size() == 3 &&
               l.tok[2].substr(1) == "lo" && l.tok[3] == std::string(1, l.tok[2][0]) + "hi" &&
               l.tok[2][0] >= 'x' && l.tok[2][0] <= 'z') {
      h.lo[l.tok[2][0] - 'x'] = a;
      h.hi[l.tok[2][0] - 'x'] = b;
    } else if (n == 6 && l.tok[3] == "xy") {
      h.triclinic = true;
    } else if (!(n >= 2 && to_int(l.tok[0], count))) {  // other "<count> <what>" lines are allowed
      return false;
    }
  }
  first_section.clear();
  return true;
}

InitialStateHeader probe_lammps(const std::string& path, int dim, LammpsHeader* out = nullptr) {
  const Fail fail = failer(path);
  std::ifstream in(path);
  if (!in) fail("cannot open the file");
  LammpsHeader h;
  std::string sec;
  if (!parse_header(in, h, sec) || h.atoms < 0 || std::isnan(h.lo[0]))
    fail(
        "is neither an HDF5 file (/particles/position, /particles/velocity, attribute box) nor a LAMMPS data "
        "file "
        "(a header with 'N atoms' and 'xlo xhi' lines)");
  if (h.triclinic)
    fail("the LAMMPS box is triclinic (xy xz yz); only an orthogonal cubic periodic box is supported");
  if (h.atoms < 1) fail("the LAMMPS header says " + std::to_string(h.atoms) + " atoms");
  const char* axis[3] = {"x", "y", "z"};
  for (int k = 0; k < dim; ++k)
    if (!(std::isfinite(h.lo[k]) && std::isfinite(h.hi[k]) && h.hi[k] > h.lo[k]))
      fail(std::string("the LAMMPS header lacks a valid '") + axis[k] + "lo " + axis[k] + "hi' line");
  const double L = h.hi[0] - h.lo[0];
  for (int k = 1; k < dim; ++k)
    if (std::fabs((h.hi[k] - h.lo[k]) - L) > 1e-12 * L)
      fail(std::string("the LAMMPS box is not cubic: xhi - xlo = ") + num(L) + ", " + axis[k] + "hi - " +
           axis[k] + "lo = " + num(h.hi[k] - h.lo[k]));
  InitialStateHeader r;
  r.format = "LAMMPS data";
  r.particles = h.atoms;
  r.box = L;
  if (out) *out = h;
  return r;
}

void read_lammps(const std::string& path, int dim, const InitialStateHeader& head, double R, std::int64_t lo,
                 std::int64_t hi, Particles& p) {
  const Fail fail = failer(path);
  LammpsHeader h;
  probe_lammps(path, dim, &h);
  std::ifstream in(path);
  std::string sec, s;
  parse_header(in, h, sec);
  const std::int64_t N = head.particles;
  const double L = head.box;
  const std::size_t n = static_cast<std::size_t>(hi - lo);
  p.reserve_total(n);
  p.nlocal = n;
  p.nghost = 0;
  std::vector<char> got_x(n, 0), got_v(n, 0);
  bool atoms = false, velocities = false;
  // Section by section; a data line belongs to the last keyword line above it.
  std::string name;
  std::int64_t rows = 0;
  auto finish = [&] {
    if ((name == "Atoms" || name == "Velocities") && rows != N)
      fail("the " + name + " section has " + std::to_string(rows) + " lines, the header says " +
           std::to_string(N) + " atoms");
  };
  auto open_section = [&](const std::string& text) {
    finish();
    const Line l = split(text);
    name = l.tok.empty() ? "" : l.tok[0];
    rows = 0;
    if (name == "Atoms") {
      if (atoms) fail("two Atoms sections");
      atoms = true;
      if (!l.comment.empty() && l.comment != "sphere")
        fail("the Atoms section is atom_style " + l.comment +
             ", expected sphere (id type diameter density x y z)");
    } else if (name == "Velocities") {
      if (velocities) fail("two Velocities sections");
      velocities = true;
    }
  };
  if (!sec.empty()) open_section(sec);
  while (std::getline(in, s)) {
    const Line l = split(s);
    if (l.tok.empty()) continue;
    if (is_section(l)) {
      open_section(s);
      continue;
    }
    if (name != "Atoms" && name != "Velocities") continue;
    ++rows;
    const bool at = name == "Atoms";
    const std::size_t want = at ? 7 : 4;
    std::int64_t lid = 0;
    if (l.tok.size() < want || !to_int(l.tok[0], lid))
      fail("line '" + s + "' of the " + name + " section is not '" +
           (at ? "id type diameter density x y z" : "id vx vy vz") + "'");
    if (lid < 1 || lid > N)
      fail(name + ": atom id " + std::to_string(lid) + " is outside 1.." + std::to_string(N));
    const std::uint64_t id = static_cast<std::uint64_t>(lid - 1);
    const std::string where = " (LAMMPS atom " + std::to_string(lid) + ")";
    double val[3] = {0, 0, 0};
    const std::size_t c0 = at ? 4 : 1;
    for (int k = 0; k < dim; ++k)
      if (!to_double(l.tok[c0 + static_cast<std::size_t>(k)], val[k]))
        fail("line '" + s + "' of the " + name + " section: '" + l.tok[c0 + static_cast<std::size_t>(k)] +
             "' is not a number");
    if (at) {
      double diam = 0;
      if (!to_double(l.tok[2], diam))
        fail("line '" + s + "' of the Atoms section: the diameter is not a number");
      if (!(std::fabs(diam - 2.0 * R) <= 1e-12 * 2.0 * R))
        fail("particle " + std::to_string(id) + where + ": diameter " + num(diam) +
             " but system.radius = " + num(R) + " (diameter " + num(2.0 * R) + ")");
      for (int k = 0; k < dim; ++k) {
        val[k] -= h.lo[k];  // a shifted box maps into [0, L)
        check_value(fail, id, where, "position", k, val[k], L, true);
      }
    } else {
      for (int k = 0; k < dim; ++k) check_value(fail, id, where, "velocity", k, val[k], L, false);
    }
    const std::int64_t i = static_cast<std::int64_t>(id);
    if (i < lo || i >= hi) continue;
    const auto q = static_cast<std::size_t>(i - lo);
    std::vector<char>& got = at ? got_x : got_v;
    if (got[q]) fail("atom id " + std::to_string(lid) + " appears twice in the " + name + " section");
    got[q] = 1;
    for (int k = 0; k < dim; ++k) (at ? p.x : p.v)[static_cast<std::size_t>(k)][q] = val[k];
    p.id[q] = id;
  }
  finish();
  if (!atoms) fail("the LAMMPS data file has no Atoms section");
  if (!velocities) fail("the LAMMPS data file has no Velocities section");
  for (std::size_t q = 0; q < n; ++q) {
    if (!got_x[q])
      fail("atom id " + std::to_string(lo + static_cast<std::int64_t>(q) + 1) +
           " is missing from the Atoms section");
    if (!got_v[q])
      fail("atom id " + std::to_string(lo + static_cast<std::int64_t>(q) + 1) +
           " is missing from the Velocities section");
    for (int k = 0; k < dim; ++k) p.a[static_cast<std::size_t>(k)][q] = 0.0;
  }
}

}  // namespace

InitialStateHeader probe_initial_state(const std::string& path, int dim) {
  return is_hdf5(path) ? probe_hdf5(path, dim) : probe_lammps(path, dim);
}

void read_initial_state(MPI_Comm comm, const std::string& path, int dim, const InitialStateHeader& head,
                        double R, Particles& p) {
  int rank = 0, size = 1;
  MPI_Comm_rank(comm, &rank);
  MPI_Comm_size(comm, &size);
  const std::int64_t N = head.particles;
  const std::int64_t lo = N * rank / size, hi = N * (rank + 1) / size;
  p.dim = dim;
  // Some problems (a duplicate id, a missing one) are seen by one rank only: agree, so every rank ends with
  // the lowest failing rank's line.
  std::unique_ptr<Error> err;
  try {
    if (head.format == "HDF5")
      read_hdf5(path, dim, head, lo, hi, p);
    else
      read_lammps(path, dim, head, R, lo, hi, p);
  } catch (const Error& e) {
    err = std::make_unique<Error>(e);
  }
  comm::agree(comm, err.get());
}

}  // namespace granular
