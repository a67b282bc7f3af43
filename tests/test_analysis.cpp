// The Analyzer (app/analysis.hpp) end to end: results independent of the rank count and of how particles are
// spread over ranks, PDF consistency, mean-flow energy, box counting across slab boundaries, the fields.h5 writer.
#include <gtest/gtest.h>
#include <hdf5.h>
#include <mpi.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <random>
#include <sstream>

#include "app/analysis.hpp"
#include "kernels/boxcount.hpp"
#include "kernels/errors.hpp"

using namespace granular;

namespace {

int world_rank() {
  int r = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &r);
  return r;
}
int world_size() {
  int s = 1;
  MPI_Comm_size(MPI_COMM_WORLD, &s);
  return s;
}

struct Set {
  int dim = 3;
  std::vector<double> x[3], v[3];
  std::size_t size() const { return x[0].size(); }
  void push(const double* xi, const double* vi) {
    for (int k = 0; k < dim; ++k) {
      x[k].push_back(xi[k]);
      v[k].push_back(vi[k]);
    }
  }
  double energy(double m) const {
    double e = 0;
    for (int k = 0; k < dim; ++k)
      for (double u : v[k]) e += 0.5 * m * u * u;
    return e;
  }
};

// A clustered gas: half uniform, half in Gaussian clumps (wrapped), thermal velocities plus a flow per clump.
// Generated identically on every rank.
Set clustered(int dim, std::size_t n, double L, unsigned seed) {
  Set s;
  s.dim = dim;
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, L);
  std::normal_distribution<double> gauss(0, 1);
  std::vector<std::array<double, 3>> centres(6);
  for (auto& c : centres)
    for (double& ck : c) ck = u(rng);
  for (std::size_t p = 0; p < n; ++p) {
    double x[3], v[3];
    if (p % 2 == 0) {
      for (int k = 0; k < dim; ++k) x[k] = u(rng);
    } else {
      const auto& c = centres[p % centres.size()];
      for (int k = 0; k < dim; ++k) {
        x[k] = std::fmod(c[k] + 0.06 * L * gauss(rng) + 2 * L, L);
        if (x[k] >= L) x[k] -= L;
      }
    }
    for (int k = 0; k < dim; ++k) v[k] = 2 * gauss(rng) + std::sin(2 * std::acos(-1.0) * x[(k + 1) % dim] / L);
    s.push(x, v);
  }
  return s;
}

// This rank's share of s under a few decompositions, none of them FFTW's slabs: uneven x-slabs, an interleaved
// random assignment weighted toward rank 0, everything on the last rank.
Set share(const Set& s, double L, int how) {
  const int rank = world_rank(), size = world_size();
  Set mine;
  mine.dim = s.dim;
  std::mt19937_64 rng(77);
  std::uniform_real_distribution<double> u(0, 1);
  for (std::size_t p = 0; p < s.size(); ++p) {
    int owner = 0;
    if (how == 0) owner = std::min(size - 1, static_cast<int>(std::pow(s.x[0][p] / L, 0.6) * size));
    if (how == 1) owner = std::min(size - 1, static_cast<int>(std::pow(u(rng), 2.0) * size));
    if (how == 2) owner = size - 1;
    if (owner != rank) continue;
    double x[3], v[3];
    for (int k = 0; k < s.dim; ++k) {
      x[k] = s.x[k][p];
      v[k] = s.v[k][p];
    }
    mine.push(x, v);
  }
  return mine;
}

Frame run(MPI_Comm comm, const AnalysisConfig& cfg, const Set& s, double E_total) {
  Analyzer an(comm, cfg);
  const double* x[3] = {s.x[0].data(), s.x[1].data(), s.x[2].data()};
  const double* v[3] = {s.v[0].data(), s.v[1].data(), s.v[2].data()};
  return an.measure(x, v, s.size(), 1.5, 7, E_total);
}

void expect_close(double a, double b, double rel, const std::string& what) {
  if (std::isnan(a) || std::isnan(b)) {
    EXPECT_EQ(std::isnan(a), std::isnan(b)) << what;
    return;
  }
  EXPECT_NEAR(a, b, rel * std::max(std::fabs(a), std::fabs(b)) + 1e-300) << what;
}
void expect_close(const std::vector<double>& a, const std::vector<double>& b, double rel, double abs,
                  const std::string& what) {
  ASSERT_EQ(a.size(), b.size()) << what;
  for (std::size_t i = 0; i < a.size(); ++i) EXPECT_NEAR(a[i], b[i], rel * std::fabs(b[i]) + abs) << what << "[" << i << "]";
}

}  // namespace

// Every result on the world communicator (any rank count, particles spread three ways) equals the one-rank
// result (MPI_COMM_SELF with all particles) to round-off: 1e-12 relative; counts (nearest grid point) give the
// same rho bit for bit, so drho2, the PDF and the box counts must then be identical.
TEST(Analysis, SameResultOnAnyDecomposition) {
  const double L = 30;
  for (int dim : {3, 2}) {
    for (bool cic : {false, true}) {
      Set all = clustered(dim, dim == 3 ? 30000 : 8000, L, 11);
      AnalysisConfig cfg;
      cfg.dim = dim;
      cfg.L = L;
      cfg.mass = 2;
      cfg.grid = dim == 3 ? 20 : 32;
      cfg.cic = cic;
      const double E = all.energy(cfg.mass);
      Frame ref = run(MPI_COMM_SELF, cfg, all, E);
      ASSERT_EQ(ref.df.size(), 2u);
      EXPECT_GT(ref.drho2, 0.1);  // really clustered
      for (int how = 0; how < 3; ++how) {
        const std::string tag = std::to_string(dim) + "D cic=" + std::to_string(cic) + " split " + std::to_string(how);
        Frame f = run(MPI_COMM_WORLD, cfg, share(all, L, how), E);
        expect_close(f.E_k, ref.E_k, 1e-12, tag + " E_k");
        expect_close(f.E_f, ref.E_f, 1e-12, tag + " E_f");
        expect_close(f.lambda, ref.lambda, 1e-12, tag + " lambda");
        EXPECT_EQ(f.K_max, ref.K_max) << tag;
        expect_close(f.spectrum, ref.spectrum, 1e-11, 1e-17, tag + " spectrum");
        EXPECT_EQ(f.spectrum_k, ref.spectrum_k) << tag;
        if (!cic) {
          EXPECT_EQ(f.drho2, ref.drho2) << tag;
          EXPECT_EQ(f.pdf, ref.pdf) << tag;
          EXPECT_EQ(f.pdf_edges, ref.pdf_edges) << tag;
          EXPECT_EQ(f.df, ref.df) << tag;
          EXPECT_EQ(f.df_err, ref.df_err) << tag;
          EXPECT_EQ(f.pdf_tail_slope, ref.pdf_tail_slope) << tag;
        } else {
          expect_close(f.drho2, ref.drho2, 1e-12, tag + " drho2");
          expect_close(f.pdf, ref.pdf, 1e-12, 0, tag + " pdf");  // the bins move with max rho by round-off
          expect_close(f.df, ref.df, 1e-12, 0, tag + " df");
          expect_close(f.pdf_tail_slope, ref.pdf_tail_slope, 1e-12, tag + " pdf slope");
        }
      }
    }
  }
}

// The PDF integrates to 1; its mean is 1 and its variance is drho2 to bin resolution: binning moves each value
// by at most w/2, so |<(rho-1)^2>_pdf - drho2| <= (w/2)(2 <|rho-1|> + w/2) <= w (sqrt(drho2) + w/4).
TEST(Analysis, PdfIsNormalizedAndMatchesVariance) {
  const double L = 30;
  Set all = clustered(3, 30000, L, 3);
  for (bool cic : {false, true}) {
    AnalysisConfig cfg;
    cfg.L = L;
    cfg.grid = 16;
    cfg.cic = cic;
    cfg.spectrum = false;
    cfg.fractal = false;
    Frame f = run(MPI_COMM_WORLD, cfg, share(all, L, 0), all.energy(1));
    if (cic) ASSERT_EQ(f.pdf.size(), 60u);
    else ASSERT_LE(f.pdf.size(), 60u);  // whole counts per bin: at most pdf_bins bins
    ASSERT_GT(f.pdf.size(), 10u);
    ASSERT_EQ(f.pdf_edges.size(), f.pdf.size() + 1);
    EXPECT_TRUE(f.spectrum.empty());
    EXPECT_TRUE(std::isnan(f.lambda));
    double integral = 0, mean = 0, var = 0;
    const double w = f.pdf_edges[1] - f.pdf_edges[0];
    for (std::size_t b = 0; b < f.pdf.size(); ++b) {
      double c = 0.5 * (f.pdf_edges[b] + f.pdf_edges[b + 1]);
      integral += f.pdf[b] * w;
      mean += c * f.pdf[b] * w;
      var += (c - 1) * (c - 1) * f.pdf[b] * w;
    }
    EXPECT_NEAR(integral, 1.0, 1e-12);
    EXPECT_NEAR(mean, 1.0, w / 2);
    EXPECT_NEAR(var, f.drho2, w * (std::sqrt(f.drho2) + w / 4));
    EXPECT_LT(f.pdf_tail_slope, 0);  // a falling tail
  }
}

// E_k is the kinetic energy of the mean flow per cell: particles sharing one velocity have E_k = E (E_f = 0);
// with each particle's velocity reversed for a neighbour in the same cell the mean flow vanishes (E_k = 0).
TEST(Analysis, MeanFlowEnergy) {
  const double L = 10, m = 3;
  Set all = clustered(3, 4000, L, 5);
  for (int k = 0; k < 3; ++k)
    for (double& u : all.v[k]) u = 0.5 + k;
  AnalysisConfig cfg;
  cfg.L = L;
  cfg.mass = m;
  cfg.grid = 8;
  for (bool cic : {false, true}) {
    cfg.cic = cic;
    Frame f = run(MPI_COMM_WORLD, cfg, share(all, L, 1), all.energy(m));
    EXPECT_NEAR(f.E_k, all.energy(m), 1e-12 * all.energy(m));
    EXPECT_NEAR(f.E_f, 0, 1e-12 * all.energy(m));
  }
  Set pairs;
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> u(0, L);
  for (int p = 0; p < 2000; ++p) {
    double x[3] = {u(rng), u(rng), u(rng)}, v[3] = {u(rng), -u(rng), u(rng)}, w[3] = {-v[0], -v[1], -v[2]};
    pairs.push(x, v);
    pairs.push(x, w);
  }
  cfg.cic = false;
  Frame f = run(MPI_COMM_WORLD, cfg, share(pairs, L, 0), pairs.energy(m));
  EXPECT_NEAR(f.E_k, 0, 1e-9);
  EXPECT_NEAR(f.E_f, pairs.energy(m), 1e-9 * pairs.energy(m));
}

// Box counting through the Analyzer, with boxes across slab boundaries: one particle at the centre of every cell
// of a level-4 Menger sponge on an 81^3 grid gives rho = 81^3 / 20^4 = 3.32 there and 0 elsewhere, so both
// thresholds (1 and 3.5) see D = log 20 / log 3 and the empty set respectively (NaN).
TEST(Analysis, FractalDimensionOfSponge) {
  const int g = 81;
  const double L = 81;
  Set s;
  const int rank = world_rank(), size = world_size();
  std::size_t count = 0;
  for (int i = 0; i < g; ++i)
    for (int j = 0; j < g; ++j)
      for (int l = 0; l < g; ++l) {
        bool keep = true;
        for (int a = i, b = j, c = l; a || b || c; a /= 3, b /= 3, c /= 3)
          if ((a % 3 == 1) + (b % 3 == 1) + (c % 3 == 1) >= 2) keep = false;
        if (!keep || static_cast<int>(count++ % 5) % size != rank) continue;
        double x[3] = {i + 0.5, j + 0.5, l + 0.5}, v[3] = {0, 0, 0};
        s.push(x, v);
      }
  AnalysisConfig cfg;
  cfg.L = L;
  cfg.grid = g;
  cfg.spectrum = false;
  cfg.pdf = false;
  Frame f = run(MPI_COMM_WORLD, cfg, s, 0);
  ASSERT_EQ(f.df.size(), 2u);
  EXPECT_NEAR(f.df[0], std::log(20.0) / std::log(3.0), 1e-12);
  EXPECT_NEAR(f.df_eps_lo[0], 1.0, 1e-12);
  EXPECT_NEAR(f.df_eps_hi[0], 9.0, 1e-12);
  EXPECT_TRUE(std::isnan(f.df[1]));
}

// A start lattice that the density boxes divide (12^3 sites with jitter on 4^3 boxes: 27 sites each) gives every
// box the same count: drho2 is 0 exactly, the count-mode PDF has one non-empty bin, the one holding rho = 1, and
// its edges lie half-way between counts; drho2_excess is then minus the shot noise 1/27. The same lattice on 5^3
// boxes (misaligned) has several bins and drho2 > 0.
TEST(Analysis, AlignedLatticeHasOnePdfBin) {
  const int side = 12;
  const double L = 24, a = L / side;
  const int rank = world_rank(), size = world_size();
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> jit(-0.05, 0.05);
  Set s;
  int q = 0;
  for (int i = 0; i < side; ++i)
    for (int j = 0; j < side; ++j)
      for (int l = 0; l < side; ++l, ++q) {
        double x[3] = {(i + 0.5 + jit(rng)) * a, (j + 0.5 + jit(rng)) * a, (l + 0.5 + jit(rng)) * a}, v[3] = {0, 0, 0};
        if (q % size == rank) s.push(x, v);
      }
  AnalysisConfig cfg;
  cfg.L = L;
  cfg.grid = 4;
  cfg.fractal = false;
  Frame f = run(MPI_COMM_WORLD, cfg, s, 0);
  EXPECT_EQ(f.drho2, 0.0);
  EXPECT_NEAR(f.drho2_excess, -1.0 / 27, 1e-15);
  int nonempty = 0;
  for (std::size_t b = 0; b < f.pdf.size(); ++b)
    if (f.pdf[b] > 0) {
      ++nonempty;
      EXPECT_LT(f.pdf_edges[b], 1.0);
      EXPECT_GT(f.pdf_edges[b + 1], 1.0);
    }
  EXPECT_EQ(nonempty, 1);
  for (std::size_t b = 0; b < f.pdf_edges.size(); ++b) {
    const double c = f.pdf_edges[b] * 27 + 0.5;  // a whole count
    EXPECT_NEAR(c, std::round(c), 1e-9);
  }
  cfg.grid = 5;
  Frame g = run(MPI_COMM_WORLD, cfg, s, 0);
  EXPECT_GT(g.drho2, 0.01);
  int several = 0;
  for (double p : g.pdf) several += p > 0;
  EXPECT_GT(several, 1);
}

// The box counting's own grid: particles on the plane x = 100.5 of a box of side 384 on a 48^3 fractal grid
// (beside a coarse 8^3 density grid) have D = 2 over the 7 whole-box sizes 1..12 cells, with their counts.
TEST(Analysis, FractalGridOfItsOwn) {
  const double L = 384;
  const int rank = world_rank(), size = world_size();
  Set s;
  int q = 0;
  for (int j = 0; j < 96; ++j)
    for (int l = 0; l < 96; ++l, ++q) {
      double x[3] = {100.5, (j + 0.5) * 4, (l + 0.5) * 4}, v[3] = {0, 0, 0};
      if (q % size == rank) s.push(x, v);
    }
  AnalysisConfig cfg;
  cfg.L = L;
  cfg.grid = 8;
  cfg.fractal_grid = 48;
  cfg.spectrum = false;
  cfg.fractal_thresholds = {1.0};
  Frame f = run(MPI_COMM_WORLD, cfg, s, 0);
  EXPECT_EQ(f.df_grid, 48);
  ASSERT_EQ(f.df_box_sizes.size(), 7u);
  EXPECT_NEAR(f.df_box_sizes.front(), 8.0, 1e-12);
  EXPECT_NEAR(f.df_box_sizes.back(), 96.0, 1e-12);
  ASSERT_EQ(f.df_counts.size(), 1u);
  EXPECT_EQ(f.df_counts[0].front(), 48 * 48);
  EXPECT_EQ(f.df_counts[0].back(), 4 * 4);
  EXPECT_NEAR(f.df[0], 2.0, 1e-12);
  EXPECT_NEAR(f.df_eps_lo[0], 8.0, 1e-12);
  EXPECT_NEAR(f.df_eps_hi[0], 96.0, 1e-12);
  // on the 8^3 density grid the same plane has only 2 box sizes
  cfg.fractal_grid = 0;
  Frame g = run(MPI_COMM_WORLD, cfg, s, 0);
  EXPECT_EQ(g.df_grid, 8);
  EXPECT_EQ(g.df_box_sizes.size(), 2u);
}

TEST(Analysis, ColumnsMatchRow) {
  AnalysisConfig cfg;
  cfg.L = 10;
  cfg.grid = 4;
  cfg.fields = false;
  Analyzer an(MPI_COMM_WORLD, cfg);
  EXPECT_EQ(an.columns(), (std::vector<std::string>{"E_k", "E_f", "drho2", "drho2_excess", "lambda", "K_max",
                                                    "pdf_slope", "df_1", "df_1_err", "df_3.5", "df_3.5_err"}));
  Frame f;
  EXPECT_EQ(an.row(f).size(), an.columns().size());
  cfg.spectrum = cfg.pdf = cfg.fractal = false;
  Analyzer bare(MPI_COMM_WORLD, cfg);
  EXPECT_EQ(bare.columns(), (std::vector<std::string>{"E_k", "E_f", "drho2", "drho2_excess"}));
  EXPECT_THROW(bare.write_frame(f), InputError);
  cfg.grid = 1;
  EXPECT_THROW(Analyzer(MPI_COMM_WORLD, cfg), InputError);
}

// fields.h5: two frames written collectively, then read back on rank 0 with plain HDF5: attributes, the density
// grid (float32, equal to the one-rank grid), the vectors; a restart appends a third frame; fields.xdmf lists all.
TEST(Analysis, FieldsFileRoundTrip) {
  const double L = 30;
  const int rank = world_rank(), size = world_size();
  // one file per ctest case (ranks and threads), so cases running at once do not share it
  const char* threads = std::getenv("OMP_NUM_THREADS");
  const std::string stem = "test_analysis_fields_np" + std::to_string(size) + "_t" + (threads ? threads : "1");
  const std::string path = stem + ".h5", xdmf = stem + ".xdmf";
  Set all = clustered(3, 20000, L, 8);
  Set mine = share(all, L, 1);
  AnalysisConfig cfg;
  cfg.L = L;
  cfg.grid = 10;
  cfg.fields_path = path;
  const double* x[3] = {mine.x[0].data(), mine.x[1].data(), mine.x[2].data()};
  const double* v[3] = {mine.v[0].data(), mine.v[1].data(), mine.v[2].data()};
  Frame f0, f1;
  {
    Analyzer an(MPI_COMM_WORLD, cfg);
    f0 = an.measure(x, v, mine.size(), 0.5, 10, 0);
    an.write_frame(f0);
    f1 = an.measure(x, v, mine.size() / 2, 1.5, 20, 0);
    an.write_frame(f1);
  }
  {
    AnalysisConfig again = cfg;
    again.fields_append = true;
    Analyzer an(MPI_COMM_WORLD, again);
    an.write_frame(an.measure(x, v, mine.size(), 2.5, 30, 0));
  }
  {  // appending to a file that does not exist starts it
    AnalysisConfig fresh = cfg;
    fresh.fields_append = true;
    fresh.fields_path = stem + "_fresh.h5";
    if (rank == 0) std::remove(fresh.fields_path.c_str());
    MPI_Barrier(MPI_COMM_WORLD);
    Analyzer an(MPI_COMM_WORLD, fresh);
    an.write_frame(an.measure(x, v, mine.size(), 0.25, 1, 0));
    int frames = -1;
    if (rank == 0) {
      hid_t file = H5Fopen(fresh.fields_path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
      H5G_info_t info;
      hid_t g = H5Gopen2(file, "/frames", H5P_DEFAULT);
      if (g >= 0 && H5Gget_info(g, &info) >= 0) frames = static_cast<int>(info.nlinks);
      H5Gclose(g);
      H5Fclose(file);
      EXPECT_EQ(frames, 1);
    }
  }
  // the one-rank grid of frame 0
  std::vector<double> ref;
  {
    AnalysisConfig c1 = cfg;
    c1.fields = false;
    Analyzer one(MPI_COMM_SELF, c1);
    const double* ax[3] = {all.x[0].data(), all.x[1].data(), all.x[2].data()};
    const double* av[3] = {all.v[0].data(), all.v[1].data(), all.v[2].data()};
    one.measure(ax, av, all.size(), 0, 0, 0);
    ref = one.density_slab();
  }
  MPI_Barrier(MPI_COMM_WORLD);
  if (rank == 0) {
    hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
    ASSERT_GE(file, 0);
    H5G_info_t info;
    hid_t frames = H5Gopen2(file, "/frames", H5P_DEFAULT);
    ASSERT_GE(H5Gget_info(frames, &info), 0);
    EXPECT_EQ(info.nlinks, 3u);
    H5Gclose(frames);
    double t = 0;
    std::int64_t step = 0;
    hid_t a = H5Aopen_by_name(file, "/frames/000001", "t", H5P_DEFAULT, H5P_DEFAULT);
    H5Aread(a, H5T_NATIVE_DOUBLE, &t);
    H5Aclose(a);
    a = H5Aopen_by_name(file, "/frames/000002", "step", H5P_DEFAULT, H5P_DEFAULT);
    H5Aread(a, H5T_NATIVE_INT64, &step);
    H5Aclose(a);
    EXPECT_EQ(t, 1.5);
    EXPECT_EQ(step, 30);
    hid_t ds = H5Dopen2(file, "/frames/000000/density", H5P_DEFAULT);
    ASSERT_GE(ds, 0);
    hid_t sp = H5Dget_space(ds);
    hsize_t dims[3] = {0, 0, 0};
    EXPECT_EQ(H5Sget_simple_extent_ndims(sp), 3);
    H5Sget_simple_extent_dims(sp, dims, nullptr);
    EXPECT_EQ(dims[0], 10u);
    EXPECT_EQ(dims[2], 10u);
    std::vector<float> rho(1000);
    ASSERT_GE(H5Dread(ds, H5T_NATIVE_FLOAT, H5S_ALL, H5S_ALL, H5P_DEFAULT, rho.data()), 0);
    H5Sclose(sp);
    H5Dclose(ds);
    ASSERT_EQ(ref.size(), rho.size());
    for (std::size_t c = 0; c < rho.size(); ++c) ASSERT_EQ(rho[c], static_cast<float>(ref[c])) << c;
    for (const char* name : {"pdf", "spectrum"}) {
      ds = H5Dopen2(file, (std::string("/frames/000001/") + name).c_str(), H5P_DEFAULT);
      ASSERT_GE(ds, 0) << name;
      const auto& want = std::string(name) == "pdf" ? f1.pdf : f1.spectrum;
      std::vector<double> got(want.size());
      ASSERT_EQ(H5Sget_simple_extent_npoints(sp = H5Dget_space(ds)), static_cast<hssize_t>(want.size()));
      H5Sclose(sp);
      H5Dread(ds, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, got.data());
      H5Dclose(ds);
      EXPECT_EQ(got, want) << name;
    }
    H5Fclose(file);
    std::ifstream in(xdmf);
    std::stringstream text;
    text << in.rdbuf();
    EXPECT_NE(text.str().find(path + ":/frames/000002/density"), std::string::npos);
    EXPECT_NE(text.str().find("<Time Value=\"2.5\"/>"), std::string::npos);
    EXPECT_NE(text.str().find("3DCoRectMesh\" Dimensions=\"11 11 11\""), std::string::npos);
  }
  MPI_Barrier(MPI_COMM_WORLD);
}

// An unwritable path fails on every rank with IOError (no hang).
TEST(Analysis, FieldsFileErrorIsCollective) {
  AnalysisConfig cfg;
  cfg.L = 10;
  cfg.grid = 4;
  cfg.fields_path = "/nonexistent-dir/fields.h5";
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);  // the expected failure need not print HDF5's error stack
  EXPECT_THROW(Analyzer(MPI_COMM_WORLD, cfg), IOError);
}
