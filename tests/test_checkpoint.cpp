// Checkpoint/restart: round trips over rank counts, rank-count independence of the file, atomicity of a
// failed write, retention, and one collective InputError per kind of bad file. Runs on any number of ranks.
#include <gtest/gtest.h>
#include <hdf5.h>
#include <mpi.h>

#include <cstdint>
#include <cstdlib>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>
#include <string>
#include <vector>

#include "engine_util.hpp"
#include "io/checkpoint.hpp"

using namespace granular;
namespace fs = std::filesystem;

namespace {

int world_rank() {
  int r = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &r);
  return r;
}
std::uint64_t mix(std::uint64_t z) {
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}
// Full-precision doubles from (id, field, component): every mantissa bit matters for the round trip.
double value(std::uint64_t id, int field, int k, double box) {
  double u = static_cast<double>(mix(id * 8 + field * 3 + k + 1) >> 11) * 0x1.0p-53;  // [0, 1)
  return field == 0 ? u * box : (u - 0.5) * (field == 1 ? 3.0 : 1e-3);
}

// The particles of a system of n ids, of which comm's rank r holds a shuffled, uneven subset
// (rank 0 gets about twice the others' share; with few ids some ranks get none).
Particles make_particles(MPI_Comm comm, std::int64_t n, int dim, double box) {
  int r = 0, size = 1;
  MPI_Comm_rank(comm, &r);
  MPI_Comm_size(comm, &size);
  Particles p;
  p.dim = dim;
  std::vector<std::uint64_t> mine;
  for (std::int64_t i = 0; i < n; ++i) {
    std::uint64_t id = static_cast<std::uint64_t>(i);
    if (static_cast<int>(mix(id ^ 0x5555) % (size + 1) % size) == r) mine.push_back(id);
  }
  std::shuffle(mine.begin(), mine.end(), std::mt19937_64(17 + r));
  p.reserve_total(mine.size());
  for (std::size_t j = 0; j < mine.size(); ++j) {
    p.id[j] = mine[j];
    for (int k = 0; k < dim; ++k) {
      p.x[k][j] = value(mine[j], 0, k, box);
      p.v[k][j] = value(mine[j], 1, k, box);
      p.a[k][j] = value(mine[j], 2, k, box);
    }
  }
  p.nlocal = mine.size();
  return p;
}

CheckpointMeta make_meta(std::int64_t step, std::int64_t n, int dim) {
  CheckpointMeta m;
  m.step = step;
  m.time = 0.1 * static_cast<double>(step) + 1e-17;
  m.dim = dim;
  m.box = 12.345678901234567;
  m.particles = n;
  m.scene_toml = "[system]\nparticles = " + std::to_string(n) + "\ndimension = " + std::to_string(dim) +
                 "\n# a comment with \"quotes\" and unicode: \xc3\xa9\n";
  m.seed = 0xfedcba9876543210ULL;
  m.rebuilds = 1234567890123LL;
  return m;
}

// Checks that p is exactly comm rank r's block of ids with the generated values, bit for bit.
void expect_block(MPI_Comm comm, const Particles& p, std::int64_t n, int dim, double box) {
  int r = 0, size = 1;
  MPI_Comm_rank(comm, &r);
  MPI_Comm_size(comm, &size);
  const std::int64_t b = n * r / size, e = n * (r + 1) / size;
  ASSERT_EQ(p.dim, dim);
  ASSERT_EQ(p.nlocal, static_cast<std::size_t>(e - b));
  EXPECT_EQ(p.nghost, 0u);
  int bad = 0;
  for (std::size_t i = 0; i < p.nlocal; ++i) {
    const std::uint64_t id = static_cast<std::uint64_t>(b) + i;
    bad += p.id[i] != id;
    for (int k = 0; k < dim; ++k) {
      // compare the bits: == would accept -0.0 for 0.0
      const double want[3] = {value(id, 0, k, box), value(id, 1, k, box), value(id, 2, k, box)};
      bad += std::memcmp(&p.x[k][i], &want[0], 8) != 0;
      bad += std::memcmp(&p.v[k][i], &want[1], 8) != 0;
      bad += std::memcmp(&p.a[k][i], &want[2], 8) != 0;
    }
  }
  EXPECT_EQ(bad, 0) << "rank " << r << " of " << size;
}

void expect_meta(const CheckpointMeta& got, const CheckpointMeta& want) {
  EXPECT_EQ(got.step, want.step);
  EXPECT_EQ(got.time, want.time);
  EXPECT_EQ(got.dim, want.dim);
  EXPECT_EQ(got.box, want.box);
  EXPECT_EQ(got.particles, want.particles);
  EXPECT_EQ(got.scene_toml, want.scene_toml);
  EXPECT_EQ(got.seed, want.seed);
  EXPECT_EQ(got.rebuilds, want.rebuilds);
  EXPECT_EQ(got.format_version, kCheckpointFormatVersion);
}

// A fresh directory shared by all ranks of the world, removed at the end.
struct TempDir {
  std::string path;
  TempDir() {
    char buf[256] = {0};
    if (world_rank() == 0) {
      std::string t = (fs::temp_directory_path() / "granular_ckpt_XXXXXX").string();
      std::strncpy(buf, t.c_str(), sizeof buf - 1);
      if (!mkdtemp(buf)) buf[0] = 0;
    }
    MPI_Bcast(buf, sizeof buf, MPI_CHAR, 0, MPI_COMM_WORLD);
    path = buf;
  }
  ~TempDir() {
    MPI_Barrier(MPI_COMM_WORLD);
    if (world_rank() == 0 && !path.empty()) fs::remove_all(path);
  }
  std::string operator/(const std::string& name) const { return (fs::path(path) / name).string(); }
};

// A communicator with the world ranks for which `in` holds (MPI_COMM_NULL elsewhere), freed on destruction.
struct SubComm {
  MPI_Comm c = MPI_COMM_NULL;
  SubComm(bool in, int color = 0) {
    MPI_Comm_split(MPI_COMM_WORLD, in ? color : MPI_UNDEFINED, world_rank(), &c);
  }
  ~SubComm() {
    if (c != MPI_COMM_NULL) MPI_Comm_free(&c);
  }
};

// Runs f and turns an exception or a fatal assertion into a failure of this rank's test only, so that a bug
// seen on some ranks (a sub-communicator, rank 0's file forging) cannot leave the others waiting in the next
// collective.
template <class F>
void guarded(F&& f) {
  try {
    f();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "unexpected exception: " << e.what();
  }
}


}  // namespace

TEST(Checkpoint, NameAndNewest) {
  EXPECT_EQ(checkpoint_name(42), "checkpoint_0000000042.h5");
  EXPECT_EQ(checkpoint_name(12345678901LL), "checkpoint_12345678901.h5");
  EXPECT_EQ(newest_checkpoint("/nonexistent/granular/dir"), "");
}

// Write and read back on the same ranks, 3D and 2D, with uneven and some empty ranks.
TEST(Checkpoint, RoundTripSameRanks) {
  TempDir dir;
  Particles q;  // reused: read must replace whatever it held (other dimension, other size)
  for (int dim : {3, 2})
    for (std::int64_t n : {std::int64_t{1001}, std::int64_t{2}, std::int64_t{1500}, std::int64_t{0}}) {
      const double box = 12.345678901234567;
      Particles p = make_particles(MPI_COMM_WORLD, n, dim, box);
      const Particles before = p;
      CheckpointMeta meta = make_meta(7 + n, n, dim);
      std::string path = write_checkpoint(MPI_COMM_WORLD, dir.path, p, meta, 0);
      EXPECT_EQ(path, dir / checkpoint_name(meta.step));
      EXPECT_EQ(p.id, before.id);  // the input is not touched
      EXPECT_EQ(p.nlocal, before.nlocal);
      CheckpointMeta got = read_checkpoint(MPI_COMM_WORLD, path, q);
      expect_meta(got, meta);
      expect_block(MPI_COMM_WORLD, q, n, dim, box);
    }
}

// Written on all P ranks, read on 1 rank and on groups of other sizes; written on 1 rank, read on P.
TEST(Checkpoint, RoundTripAcrossRankCounts) {
  TempDir dir;
  const std::int64_t n = 777;
  const int dim = 3;
  const double box = 12.345678901234567;
  Particles p = make_particles(MPI_COMM_WORLD, n, dim, box);
  const CheckpointMeta meta = make_meta(100, n, dim);
  const std::string path = write_checkpoint(MPI_COMM_WORLD, dir.path, p, meta, 0);
  {
    SubComm one(world_rank() == 0);
    if (one.c != MPI_COMM_NULL)
      guarded([&] {
        Particles q;
        expect_meta(read_checkpoint(one.c, path, q), meta);
        expect_block(one.c, q, n, dim, box);
      });
  }
  {
    SubComm halves(true, world_rank() % 2);  // sizes ceil(P/2) and floor(P/2): 1 and 2 ranks on 3
    guarded([&] {
      Particles q;
      expect_meta(read_checkpoint(halves.c, path, q), meta);
      expect_block(halves.c, q, n, dim, box);
    });
  }
  {
    TempDir dir1;
    std::string path1;
    {
      SubComm one(world_rank() == 0);
      if (one.c != MPI_COMM_NULL)
        guarded([&] {
          Particles all = make_particles(one.c, n, dim, box);
          path1 = write_checkpoint(one.c, dir1.path, all, meta, 0);
        });
    }
    MPI_Barrier(MPI_COMM_WORLD);
    Particles q;
    expect_meta(read_checkpoint(MPI_COMM_WORLD, dir1 / checkpoint_name(meta.step), q), meta);
    expect_block(MPI_COMM_WORLD, q, n, dim, box);
  }
}

// The file written by P ranks and by 1 rank are the same bytes (ids in order, no timestamps).
TEST(Checkpoint, FileIndependentOfRankCount) {
  TempDir dir_p, dir_1;
  const std::int64_t n = 1234;
  const int dim = 2;
  const double box = 3.5;
  const CheckpointMeta meta = make_meta(5, n, dim);
  Particles p = make_particles(MPI_COMM_WORLD, n, dim, box);
  const std::string a = write_checkpoint(MPI_COMM_WORLD, dir_p.path, p, meta, 0);
  std::string b;
  {
    SubComm one(world_rank() == 0);
    if (one.c != MPI_COMM_NULL)
      guarded([&] {
        Particles all = make_particles(one.c, n, dim, box);
        b = write_checkpoint(one.c, dir_1.path, all, meta, 0);
      });
  }
  MPI_Barrier(MPI_COMM_WORLD);
  if (world_rank() == 0) {
    std::vector<char> fa = granular::testing::file_bytes(a), fb = granular::testing::file_bytes(b);
    EXPECT_GT(fa.size(), static_cast<std::size_t>(n) * (8 + 3 * 8 * dim));
    EXPECT_TRUE(fa == fb) << a << " (" << fa.size() << " bytes) differs from " << b << " (" << fb.size()
                          << " bytes)";
    // and the stored checksums agree, read with plain serial HDF5
    auto checksum = [](const std::string& f) {
      std::uint64_t c = 0;
      hid_t file = H5Fopen(f.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
      hid_t at = H5Aopen(file, "checksum", H5P_DEFAULT);
      H5Aread(at, H5T_NATIVE_UINT64, &c);
      H5Aclose(at);
      H5Fclose(file);
      return c;
    };
    EXPECT_EQ(checksum(a), checksum(b));
    EXPECT_NE(checksum(a), 0u);
  }
  // Restart and checkpoint at once (the ranks then hold their id blocks already): the same bytes again.
  TempDir dir_r;
  Particles q;
  read_checkpoint(MPI_COMM_WORLD, a, q);
  const std::string c = write_checkpoint(MPI_COMM_WORLD, dir_r.path, q, meta, 0);
  if (world_rank() == 0) {
    EXPECT_TRUE(granular::testing::file_bytes(a) == granular::testing::file_bytes(c)) << "rewriting a restarted state changed the file";
  }
}

// The writer's rounds (forced with a tiny chunk, so even one rank redistributes) give the bytes of the
// direct write of one rank holding every particle, for uneven distributions (some ranks may hold none).
TEST(Checkpoint, RoundsGiveTheBytesOfTheDirectWrite) {
  int size = 1;
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  const std::pair<std::int64_t, int> cases[] = {{1000, 3}, {777, 2}, {5, 3}};
  for (const auto& nd : cases) {
    const std::int64_t n = nd.first;
    const int dim = nd.second;
    const double box = 4.25;
    const CheckpointMeta meta = make_meta(9, n, dim);
    TempDir dir_1;
    std::string direct;
    {
      SubComm one(world_rank() == 0);
      if (one.c != MPI_COMM_NULL)
        guarded([&] {
          Particles all = make_particles(one.c, n, dim, box);
          long long rounds = -1;
          direct = write_checkpoint(one.c, dir_1.path, all, meta, 0, {0, &rounds});
          EXPECT_EQ(rounds, 0) << "one rank holds its block: no rounds";
        });
    }
    Particles p = make_particles(MPI_COMM_WORLD, n, dim, box);
    const std::int64_t block = (n + size - 1) / size;
    for (std::size_t chunk : {std::size_t{1}, std::size_t{7}, std::size_t{64}}) {
      TempDir dir;
      long long rounds = -1;
      const std::string f = write_checkpoint(MPI_COMM_WORLD, dir.path, p, meta, 0, {chunk, &rounds});
      EXPECT_EQ(rounds, (block + static_cast<std::int64_t>(chunk) - 1) / static_cast<std::int64_t>(chunk))
          << "chunk " << chunk;
      if (world_rank() == 0) {
        EXPECT_TRUE(granular::testing::file_bytes(f) == granular::testing::file_bytes(direct))
            << "n " << n << " dim " << dim << " chunk " << chunk << " on " << size << " ranks: " << f
            << " differs from " << direct;
      }
      Particles q;
      read_checkpoint(MPI_COMM_WORLD, f, q);
      expect_block(MPI_COMM_WORLD, q, n, dim, box);
    }
  }
  // A duplicate id seen only in a round (both copies in one round's rows) is an InputError on every rank.
  TempDir dir;
  const std::int64_t n = 60;
  Particles p = make_particles(MPI_COMM_WORLD, n, 3, 1.0);
  if (world_rank() == 0 && p.nlocal >= 2) p.id[1] = p.id[0];
  try {
    write_checkpoint(MPI_COMM_WORLD, dir.path, p, make_meta(1, n, 3), 0, {4, nullptr});
    ADD_FAILURE() << "duplicate ids accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("unique"), std::string::npos) << e.what();
  }
  MPI_Barrier(MPI_COMM_WORLD);
  EXPECT_EQ(newest_checkpoint(dir.path), "");
}

// A write that fails half-way leaves the previous checkpoint intact and no file under the final name.
TEST(Checkpoint, FailedWriteLeavesPreviousIntact) {
  TempDir dir;
  const std::int64_t n = 500;
  const int dim = 3;
  const double box = 12.345678901234567;
  Particles p = make_particles(MPI_COMM_WORLD, n, dim, box);
  const CheckpointMeta m10 = make_meta(10, n, dim);
  const std::string good = write_checkpoint(MPI_COMM_WORLD, dir.path, p, m10, 3);
  const std::vector<char> good_bytes = world_rank() == 0 ? granular::testing::file_bytes(good) : std::vector<char>();

  CheckpointWriteOptions fail;
  fail.fail_half_way = true;
  // a new step, and a rewrite of the same step (over the existing final name)
  CheckpointMeta m20 = make_meta(20, n, dim), m10b = m10;
  m10b.time = 99.0;
  for (const CheckpointMeta* m : {&m20, &m10b}) {
    try {
      write_checkpoint(MPI_COMM_WORLD, dir.path, p, *m, 3, fail);
      ADD_FAILURE() << "the injected failure did not throw";
    } catch (const IOError& e) {
      EXPECT_NE(std::string(e.what()).find("injected failure"), std::string::npos) << e.what();
    }
  }
  MPI_Barrier(MPI_COMM_WORLD);
  EXPECT_FALSE(fs::exists(dir / checkpoint_name(20)));
  EXPECT_FALSE(fs::exists(dir / (checkpoint_name(20) + ".tmp")));
  EXPECT_FALSE(fs::exists(dir / (checkpoint_name(10) + ".tmp")));
  EXPECT_EQ(newest_checkpoint(dir.path), good);
  if (world_rank() == 0) {
    EXPECT_TRUE(granular::testing::file_bytes(good) == good_bytes);
  }
  Particles q;
  expect_meta(read_checkpoint(MPI_COMM_WORLD, good, q), m10);
  expect_block(MPI_COMM_WORLD, q, n, dim, box);
}

// keep = K leaves the newest K checkpoints up to the step written, never a later one (it is not this state's
// history); temporaries and other files are neither counted nor removed.
TEST(Checkpoint, RetentionKeepsNewest) {
  TempDir dir;
  const std::int64_t n = 50;
  Particles p = make_particles(MPI_COMM_WORLD, n, 3, 1.0);
  if (world_rank() == 0) {
    std::ofstream(dir / "checkpoint_0000009999.h5.tmp") << "partial";
    std::ofstream(dir / "checkpoint_notastep.h5") << "x";
    std::ofstream(dir / "notes.txt") << "x";
  }
  MPI_Barrier(MPI_COMM_WORLD);
  for (std::int64_t step : {3, 1, 5, 2, 4})
    write_checkpoint(MPI_COMM_WORLD, dir.path, p, make_meta(step, n, 3), 2);
  MPI_Barrier(MPI_COMM_WORLD);
  // steps written 3,1,5,2,4 with keep 2: after the last write the newest two up to step 4 are 3 and 4; 5 stays
  for (std::int64_t step : {1, 2}) EXPECT_FALSE(fs::exists(dir / checkpoint_name(step))) << step;
  for (std::int64_t step : {3, 4, 5}) EXPECT_TRUE(fs::exists(dir / checkpoint_name(step))) << step;
  EXPECT_TRUE(fs::exists(dir / "checkpoint_0000009999.h5.tmp"));
  EXPECT_TRUE(fs::exists(dir / "checkpoint_notastep.h5"));
  EXPECT_TRUE(fs::exists(dir / "notes.txt"));
  EXPECT_EQ(newest_checkpoint(dir.path), dir / checkpoint_name(5));
  write_checkpoint(MPI_COMM_WORLD, dir.path, p, make_meta(6, n, 3), 0);  // keep 0: keep all
  MPI_Barrier(MPI_COMM_WORLD);
  EXPECT_TRUE(fs::exists(dir / checkpoint_name(4)));
  EXPECT_EQ(newest_checkpoint(dir.path), dir / checkpoint_name(6));
}

// The file just written survives its own retention even when the folder holds later steps (a run into a folder
// of an older, longer run): keep = 1 after step 9 leaves both 2 and 9.
TEST(Checkpoint, RetentionKeepsTheFileJustWritten) {
  TempDir dir;
  const std::int64_t n = 50;
  Particles p = make_particles(MPI_COMM_WORLD, n, 3, 1.0);
  write_checkpoint(MPI_COMM_WORLD, dir.path, p, make_meta(9, n, 3), 1);
  const std::string path = write_checkpoint(MPI_COMM_WORLD, dir.path, p, make_meta(2, n, 3), 1);
  MPI_Barrier(MPI_COMM_WORLD);
  EXPECT_TRUE(fs::exists(path));
  EXPECT_TRUE(fs::exists(dir / checkpoint_name(9)));
}

// Bad arguments to write_checkpoint are InputErrors on every rank, and write nothing.
TEST(Checkpoint, WriteRejectsBadParticles) {
  TempDir dir;
  const std::int64_t n = 40;
  Particles p = make_particles(MPI_COMM_WORLD, n, 3, 1.0);
  EXPECT_THROW(write_checkpoint(MPI_COMM_WORLD, dir.path, p, make_meta(1, n + 1, 3), 0), InputError);
  EXPECT_THROW(write_checkpoint(MPI_COMM_WORLD, dir.path, p, make_meta(1, n, 2), 0), InputError);
  if (world_rank() == 0 && p.nlocal >= 2) p.id[1] = p.id[0];  // a duplicate (and one id missing)
  try {
    write_checkpoint(MPI_COMM_WORLD, dir.path, p, make_meta(1, n, 3), 0);
    ADD_FAILURE() << "duplicate ids accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("unique"), std::string::npos) << e.what();
  }
  MPI_Barrier(MPI_COMM_WORLD);
  EXPECT_EQ(newest_checkpoint(dir.path), "");
}

namespace {

// Serial HDF5 edits on rank 0, to forge bad files.
void rewrite_int_attr(const std::string& f, const char* name, hid_t mem_type, const void* v) {
  hid_t file = H5Fopen(f.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  hid_t at = H5Aopen(file, name, H5P_DEFAULT);
  ASSERT_GE(at, 0);
  EXPECT_GE(H5Awrite(at, mem_type, v), 0);
  H5Aclose(at);
  H5Fclose(file);
}

haddr_t dataset_offset(const std::string& f, const char* name) {
  hid_t file = H5Fopen(f.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  hid_t ds = H5Dopen2(file, name, H5P_DEFAULT);
  haddr_t off = H5Dget_offset(ds);
  H5Dclose(ds);
  H5Fclose(file);
  return off;
}

}  // namespace

// Every kind of bad file gives an InputError naming the problem, with the same message on every rank.
TEST(Checkpoint, BadFilesAreInputErrorsOnEveryRank) {
  TempDir dir;
  const std::int64_t n = 300;
  const int dim = 3;
  Particles p = make_particles(MPI_COMM_WORLD, n, dim, 2.0);
  const std::string good = write_checkpoint(MPI_COMM_WORLD, dir.path, p, make_meta(1, n, dim), 0);
  struct Case {
    std::string file, expect;
  };
  std::vector<Case> cases = {
      {dir / "missing.h5", "no such file"},
      {dir / "truncated.h5", "truncated"},
      {dir / "random.h5", "not an HDF5 file"},
      {dir / "empty.h5", "not an HDF5 file"},
      {dir / "foreign.h5", "not a granular checkpoint (no /particles/id)"},
      {dir / "noaccel.h5", "not a granular checkpoint (no /particles/acceleration)"},
      {dir / "nocreator.h5", "not a granular checkpoint (no creator attribute)"},
      {dir / "flipped_data.h5", "checksum mismatch"},
      {dir / "flipped_checksum.h5", "checksum mismatch"},
      {dir / "changed_seed.h5", "checksum mismatch"},
      {dir / "newer.h5", "format version 3 is newer than this build's 1"},
      {dir / "badshape.h5", "/particles/velocity has shape (299 x 3), expected (300 x 3)"},
      {dir.path, "not a regular file"},
  };
  if (world_rank() == 0)
    guarded([&] {
      const std::vector<char> bytes = granular::testing::file_bytes(good);
      auto put = [&](const std::string& name, const std::vector<char>& b) {
        std::ofstream(dir / name, std::ios::binary).write(b.data(), static_cast<std::streamsize>(b.size()));
      };
      put("truncated.h5", std::vector<char>(bytes.begin(), bytes.begin() + bytes.size() / 2));
      std::vector<char> rnd(4096);
      std::mt19937 g(3);
      for (auto& c : rnd) c = static_cast<char>(g());
      put("random.h5", rnd);
      put("empty.h5", {});
      {
        hid_t f = H5Fcreate((dir / "foreign.h5").c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
        hsize_t dims[1] = {10};
        hid_t sp = H5Screate_simple(1, dims, nullptr);
        hid_t ds = H5Dcreate2(f, "data", H5T_NATIVE_DOUBLE, sp, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
        H5Dclose(ds);
        H5Sclose(sp);
        H5Fclose(f);
      }
      for (const char* name : {"noaccel.h5", "nocreator.h5", "badshape.h5"}) {
        put(name, bytes);
        hid_t f = H5Fopen((dir / name).c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
        if (std::string(name) == "noaccel.h5") H5Ldelete(f, "/particles/acceleration", H5P_DEFAULT);
        if (std::string(name) == "nocreator.h5") H5Adelete(f, "creator");
        if (std::string(name) == "badshape.h5") {
          H5Ldelete(f, "/particles/velocity", H5P_DEFAULT);
          hsize_t dims[2] = {static_cast<hsize_t>(n - 1), static_cast<hsize_t>(dim)};
          hid_t sp = H5Screate_simple(2, dims, nullptr);
          hid_t ds =
              H5Dcreate2(f, "/particles/velocity", H5T_IEEE_F64LE, sp, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
          H5Dclose(ds);
          H5Sclose(sp);
        }
        H5Fclose(f);
      }
      {
        std::vector<char> b = bytes;
        haddr_t off = dataset_offset(good, "/particles/velocity");
        ASSERT_NE(off, HADDR_UNDEF);
        b[off + 8 * 100 + 3] ^= 0x10;  // one bit of one velocity component
        put("flipped_data.h5", b);
      }
      put("flipped_checksum.h5", bytes);
      put("changed_seed.h5", bytes);
      put("newer.h5", bytes);
      std::uint64_t c = 0;
      {
        hid_t f = H5Fopen(good.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
        hid_t at = H5Aopen(f, "checksum", H5P_DEFAULT);
        H5Aread(at, H5T_NATIVE_UINT64, &c);
        H5Aclose(at);
        H5Fclose(f);
      }
      c ^= 1u << 20;
      rewrite_int_attr(dir / "flipped_checksum.h5", "checksum", H5T_NATIVE_UINT64, &c);
      const std::uint64_t seed = 1;
      rewrite_int_attr(dir / "changed_seed.h5", "seed", H5T_NATIVE_UINT64, &seed);
      const int v3 = 3;
      rewrite_int_attr(dir / "newer.h5", "format_version", H5T_NATIVE_INT, &v3);
    });
  MPI_Barrier(MPI_COMM_WORLD);
  for (const Case& c : cases) {
    std::string msg;
    try {
      Particles q;
      read_checkpoint(MPI_COMM_WORLD, c.file, q);
      ADD_FAILURE() << c.file << " was accepted";
    } catch (const InputError& e) {
      msg = e.what();
    } catch (const std::exception& e) {
      ADD_FAILURE() << c.file << ": not an InputError: " << e.what();
    }
    EXPECT_NE(msg.find(c.expect), std::string::npos) << "got: " << msg << "\nwanted: " << c.expect;
    EXPECT_EQ(msg.rfind("checkpoint " + c.file + ": ", 0), 0u) << msg;
    EXPECT_EQ(msg.find('\n'), std::string::npos) << msg;
    // the same message on every rank
    std::vector<char> m0(msg.begin(), msg.end());
    int len = static_cast<int>(m0.size());
    MPI_Bcast(&len, 1, MPI_INT, 0, MPI_COMM_WORLD);
    m0.resize(len);
    MPI_Bcast(m0.data(), len, MPI_CHAR, 0, MPI_COMM_WORLD);
    EXPECT_EQ(msg, std::string(m0.begin(), m0.end()));
  }
  // the good file is still good
  Particles q;
  EXPECT_NO_THROW(read_checkpoint(MPI_COMM_WORLD, good, q));
}

// A snapshot of a sub-box holds exactly the particles inside it, and its XDMF names the datasets.
// A file whose checksum is valid but whose state the engine cannot continue: a non-finite position, velocity or
// acceleration, or a position outside [0, box). One InputError on every rank, naming the particle and field.
TEST(Checkpoint, NonFiniteOrOutsideValuesAreInputErrors) {
  TempDir dir;
  const std::int64_t n = 200;
  const int dim = 3;
  const CheckpointMeta meta = make_meta(1, n, dim);
  struct Case {
    int field, k;
    double value;
    std::string expect;
  };
  const Case cases[] = {{0, 1, NAN, "particle 77: position[1] = nan is not finite"},
                        {1, 2, INFINITY, "particle 77: velocity[2] = inf is not finite"},
                        {2, 0, -INFINITY, "particle 77: acceleration[0] = -inf is not finite"},
                        {0, 0, meta.box, "particle 77: position[0] = 12.345678901234567 is outside the box [0, 12.3"},
                        {0, 2, -1e-300, "particle 77: position[2] = -1e-300 is outside the box"}};
  for (const Case& c : cases) {
    Particles p = make_particles(MPI_COMM_WORLD, n, dim, 2.0);
    auto& f = c.field == 0 ? p.x : c.field == 1 ? p.v : p.a;
    for (std::size_t j = 0; j < p.nlocal; ++j)
      if (p.id[j] == 77) f[static_cast<std::size_t>(c.k)][j] = c.value;
    const std::string path = write_checkpoint(MPI_COMM_WORLD, dir.path, p, meta, 0);
    Particles q;
    std::string msg;
    try {
      read_checkpoint(MPI_COMM_WORLD, path, q);
    } catch (const InputError& e) {
      msg = e.what();
    }
    EXPECT_NE(msg.find(c.expect), std::string::npos) << "got: " << msg;
  }
}

TEST(Checkpoint, SnapshotOfSubBox) {
  TempDir dir;
  const std::int64_t n = 2000;
  const int dim = 3;
  const double box = 10.0;
  Particles p = make_particles(MPI_COMM_WORLD, n, dim, box);
  const double lo[3] = {2.0, 0.0, 5.0}, hi[3] = {7.0, 10.0, 10.0};
  const std::string path = dir / "snap.h5";
  write_snapshot(MPI_COMM_WORLD, path, p, lo, hi, 1.5);
  write_snapshot(MPI_COMM_WORLD, dir / "all.h5", p, nullptr, nullptr, 1.5);
  write_snapshot(MPI_COMM_WORLD, dir / "none.h5", p, lo, lo, 1.5);  // an empty box
  MPI_Barrier(MPI_COMM_WORLD);
  if (world_rank() != 0) return;
  std::vector<std::uint64_t> inside;
  for (std::int64_t i = 0; i < n; ++i) {
    bool in = true;
    for (int k = 0; k < dim; ++k) {
      double x = value(static_cast<std::uint64_t>(i), 0, k, box);
      in = in && x >= lo[k] && x < hi[k];
    }
    if (in) inside.push_back(static_cast<std::uint64_t>(i));
  }
  ASSERT_GT(inside.size(), 100u);
  ASSERT_LT(inside.size(), static_cast<std::size_t>(n));
  auto check = [&](const std::string& f, std::size_t m) {
    hid_t file = H5Fopen(f.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
    ASSERT_GE(file, 0);
    hid_t ds = H5Dopen2(file, "/position", H5P_DEFAULT);
    hid_t sp = H5Dget_space(ds);
    hsize_t dims[2] = {0, 0};
    H5Sget_simple_extent_dims(sp, dims, nullptr);
    EXPECT_EQ(dims[0], m);
    EXPECT_EQ(dims[1], 3u);
    std::vector<double> x(m * 3);
    H5Dread(ds, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, x.data());
    H5Sclose(sp);
    H5Dclose(ds);
    std::vector<std::uint64_t> id(m);
    ds = H5Dopen2(file, "/id", H5P_DEFAULT);
    H5Dread(ds, H5T_NATIVE_UINT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, id.data());
    H5Dclose(ds);
    H5Fclose(file);
    int bad = 0;
    for (std::size_t j = 0; j < m; ++j)
      for (int k = 0; k < 3; ++k) bad += x[j * 3 + k] != value(id[j], 0, k, box);
    EXPECT_EQ(bad, 0);
    std::sort(id.begin(), id.end());
    if (m == inside.size()) {
      EXPECT_EQ(id, inside);
    }
  };
  check(path, inside.size());
  check(dir / "all.h5", static_cast<std::size_t>(n));
  check(dir / "none.h5", 0);
  std::ifstream x(path + ".xdmf");
  std::string xml((std::istreambuf_iterator<char>(x)), {});
  EXPECT_NE(xml.find("Polyvertex"), std::string::npos);
  EXPECT_NE(xml.find("NumberOfElements=\"" + std::to_string(inside.size()) + "\""), std::string::npos);
  EXPECT_NE(xml.find("snap.h5:/position"), std::string::npos);
  EXPECT_NE(xml.find("snap.h5:/velocity"), std::string::npos);
}

// A directory that cannot be made is an IOError on every rank, and leaves nothing behind.
TEST(Checkpoint, UnwritableDirectoryIsIOError) {
  TempDir dir;
  if (world_rank() == 0) std::ofstream(dir / "plainfile") << "x";
  MPI_Barrier(MPI_COMM_WORLD);
  Particles p = make_particles(MPI_COMM_WORLD, 20, 3, 1.0);
  try {
    write_checkpoint(MPI_COMM_WORLD, dir / "plainfile", p, make_meta(1, 20, 3), 1);
    ADD_FAILURE() << "writing under a regular file succeeded";
  } catch (const IOError& e) {
    EXPECT_NE(std::string(e.what()).find("cannot create directory"), std::string::npos) << e.what();
  }
  try {
    write_checkpoint(MPI_COMM_WORLD, dir / "plainfile/sub", p, make_meta(1, 20, 3), 1);
    ADD_FAILURE() << "writing under a regular file succeeded";
  } catch (const IOError& e) {
    EXPECT_EQ(e.code, kExitIO);
  }
}
