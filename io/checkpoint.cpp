// Parallel-HDF5 checkpoints (see checkpoint.hpp for the layout and the checksum).
//
// Error discipline: every step that can fail on some ranks only runs inside `collectively`, which ends with
// comm::agree, so all ranks leave a step together, either all continuing or all throwing the same error. HDF5
// calls that are collective (file create/open/close, dataset create, H5Dwrite/H5Dread with a collective
// transfer) are each followed by such an agreement before the next collective call, so a failure on one rank
// can never leave the others waiting in a collective it will not enter. On the unwind, handles close in the
// same order on all ranks.
//
// Trade-offs: the writer moves the rows into id blocks (MPI_Alltoallv) rather than writing scattered rows
// with point selections; that keeps every rank's file selection one contiguous hyperslab, which MPI-IO
// collective buffering handles best, and makes the file independent of the decomposition. The rows travel in
// bounded rounds, not as one full copy, so a checkpoint adds a small fraction to the peak memory (see
// RoundPlan). Datasets are contiguous (no chunking, no compression: the data are random doubles that do not
// compress) with fill values off, so space allocation does not write the file twice.
#include "io/checkpoint.hpp"

#include <fcntl.h>
#include <hdf5.h>
#include <unistd.h>

#include <fmt/format.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <climits>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <system_error>
#include <utility>
#include <thread>
#include <vector>

#include "comm/collective.hpp"
#include "comm/exchange.hpp"
#include "io/values.hpp"

namespace granular {

namespace fs = std::filesystem;

namespace {

// A dataset written by write_checkpoint and write_snapshot: ids or one of the (N x d) fields.
struct Item {
  const char* name;
  hid_t file_type, mem_type;
  int cols;
  const std::array<std::vector<double>, 3>* field;  // null: the ids
};

using u64 = std::uint64_t;

// ---- checksum ---------------------------------------------------------------------------------------------
constexpr u64 kGolden = 0x9e3779b97f4a7c15ULL;
inline u64 mix(u64 z) {  // splitmix64 finaliser: a bijection with full avalanche
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}
inline u64 bits(double d) {
  u64 u;
  std::memcpy(&u, &d, sizeof u);
  return u;
}

// Sum of the hashes of rows [0, n), row j being particle where[j] of the SoA arrays of p.
u64 particle_hash_sum(const Particles& p, std::size_t n, const std::size_t* where) {
  const int d = p.dim;
  u64 s = 0;
  for (std::size_t j = 0; j < n; ++j) {
    const std::size_t i = where ? where[j] : j;
    u64 h = mix(p.id[i] + kGolden);
    for (const auto* f : {&p.x, &p.v, &p.a})
      for (int k = 0; k < d; ++k) h = mix(h ^ bits((*f)[k][i]));
    s += h;
  }
  return s;
}

u64 meta_hash(const CheckpointMeta& m) {
  u64 h = kGolden;
  auto in = [&h](u64 w) { h = mix(h ^ w); };
  in(static_cast<u64>(m.format_version));
  in(static_cast<u64>(m.step));
  in(bits(m.time));
  in(bits(m.box));
  in(static_cast<u64>(m.dim));
  in(static_cast<u64>(m.particles));
  in(m.seed);
  in(static_cast<u64>(m.rebuilds));
  const std::string& s = m.scene_toml;
  for (std::size_t i = 0; i < s.size(); i += 8) {
    u64 w = 0;
    for (std::size_t j = 0; j < 8 && i + j < s.size(); ++j)
      w |= static_cast<u64>(static_cast<unsigned char>(s[i + j])) << (8 * j);
    in(w);
  }
  in(static_cast<u64>(s.size()));
  return h;
}

u64 global_checksum(MPI_Comm comm, u64 local_sum, const CheckpointMeta& m) {
  u64 total = 0;  // unsigned MPI_SUM wraps mod 2^64: exact and order-independent
  comm::check_mpi(MPI_Allreduce(&local_sum, &total, 1, MPI_UINT64_T, MPI_SUM, comm), "checkpoint checksum");
  return mix(total ^ meta_hash(m));
}

std::string hex(u64 v) {
  char buf[19];
  std::snprintf(buf, sizeof buf, "0x%016llx", static_cast<unsigned long long>(v));
  return buf;
}

// ---- collective error handling ----------------------------------------------------------------------------
[[noreturn]] void rethrow_typed(const Error& e) {
  switch (e.code) {
    case kExitInput:
      throw InputError(e.what());
    case kExitUnstable:
      throw UnstableError(e.what());
    default:
      throw IOError(e.what());
  }
}

// Runs f on every rank, then agrees: if it failed anywhere, every rank throws the same typed error.
template <class F>
void collectively(MPI_Comm comm, F&& f) {
  std::unique_ptr<Error> err;
  try {
    f();
  } catch (const Error& e) {
    err = std::make_unique<Error>(e);
  } catch (const std::exception& e) {
    err = std::make_unique<IOError>(e.what());
  }
  try {
    comm::agree(comm, err.get());
  } catch (const Error& e) {
    rethrow_typed(e);
  }
}

// ---- HDF5 plumbing --------------------------------------------------------------------------------------
// Turns off HDF5's automatic error-stack printing for the duration of a call, and restores what was there.
class QuietHdf5 {
 public:
  QuietHdf5() {
    H5Eget_auto2(H5E_DEFAULT, &func_, &data_);
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  }
  ~QuietHdf5() { H5Eset_auto2(H5E_DEFAULT, func_, data_); }
  QuietHdf5(const QuietHdf5&) = delete;
  QuietHdf5& operator=(const QuietHdf5&) = delete;

 private:
  H5E_auto2_t func_ = nullptr;
  void* data_ = nullptr;
};

herr_t collect_desc(unsigned, const H5E_error2_t* e, void* data) {
  if (e->desc && *e->desc) static_cast<std::vector<std::string>*>(data)->emplace_back(e->desc);
  return 0;
}
// The HDF5 error stack, outermost first, and clears it.
std::vector<std::string> h5_errors() {
  std::vector<std::string> d;
  H5Ewalk2(H5E_DEFAULT, H5E_WALK_DOWNWARD, collect_desc, &d);
  H5Eclear2(H5E_DEFAULT);
  return d;
}
std::string innermost(const std::vector<std::string>& d) {
  return d.empty() ? "unknown HDF5 error" : d.back();
}

// Owns an hid_t and closes it with the right H5?close on scope exit.
class Hid {
 public:
  Hid() = default;
  Hid(hid_t id, herr_t (*close)(hid_t)) : id_(id), close_(close) {}
  Hid(Hid&& o) noexcept : id_(std::exchange(o.id_, -1)), close_(o.close_) {}
  Hid& operator=(Hid&& o) noexcept {
    if (this != &o) {
      reset();
      id_ = std::exchange(o.id_, -1);
      close_ = o.close_;
    }
    return *this;
  }
  Hid(const Hid&) = delete;
  Hid& operator=(const Hid&) = delete;
  ~Hid() { reset(); }
  hid_t get() const { return id_; }
  // Closes now and reports the status (for the file, where a failed close means data may not have reached
  // disk).
  herr_t close() {
    herr_t rc = id_ >= 0 && close_ ? close_(id_) : 0;
    id_ = -1;
    return rc;
  }

 private:
  void reset() {
    if (id_ >= 0 && close_) close_(id_);
    id_ = -1;
  }
  hid_t id_ = -1;
  herr_t (*close_)(hid_t) = nullptr;
};

// Turns failed HDF5 calls into errors of the right kind with a prefix naming the file.
struct Checker {
  std::string prefix;  // "checkpoint <path>: " or "write_checkpoint <path>: "
  bool input;          // reading: a bad file is bad input (exit 2); writing: an I/O failure (exit 4)
  [[noreturn]] void fail(const std::string& msg) const {
    if (input) throw InputError(prefix + msg);
    throw IOError(prefix + msg);
  }
  hid_t id(hid_t h, const char* what) const {
    if (h < 0) fail(std::string(what) + " failed (" + innermost(h5_errors()) + ")");
    return h;
  }
  void ok(herr_t rc, const char* what) const {
    if (rc < 0) fail(std::string(what) + " failed (" + innermost(h5_errors()) + ")");
  }
  Hid space(int rank, const hsize_t* dims) const {
    return Hid(id(H5Screate_simple(rank, dims, nullptr), "H5Screate_simple"), H5Sclose);
  }
};

Hid make_fapl(MPI_Comm comm, const Checker& ck, bool writing) {
  Hid fapl(ck.id(H5Pcreate(H5P_FILE_ACCESS), "H5Pcreate(file access)"), H5Pclose);
  ck.ok(H5Pset_fapl_mpio(fapl.get(), comm, MPI_INFO_NULL), "H5Pset_fapl_mpio");
  // Metadata reads: one rank reads and broadcasts instead of P ranks hitting the same blocks. Metadata writes
  // stay independent (HDF5's default): the collective metadata write can fill the free gaps between entries
  // with stale bytes of the process's earlier files (ctest Checkpoint.RoundsGiveTheBytesOfTheDirectWrite on 3
  // ranks), which would make the bytes depend on history; a file's metadata is a few KiB.
  if (writing)
    ck.ok(H5Pset_coll_metadata_write(fapl.get(), false), "H5Pset_coll_metadata_write");
  else
    ck.ok(H5Pset_all_coll_metadata_ops(fapl.get(), true), "H5Pset_all_coll_metadata_ops");
  return fapl;
}

// Creation properties that make the file bytes independent of when (and by how many ranks) it was written.
Hid make_dcpl(const Checker& ck) {
  Hid dcpl(ck.id(H5Pcreate(H5P_DATASET_CREATE), "H5Pcreate(dataset create)"), H5Pclose);
  ck.ok(H5Pset_obj_track_times(dcpl.get(), false), "H5Pset_obj_track_times");
  ck.ok(H5Pset_fill_time(dcpl.get(), H5D_FILL_TIME_NEVER), "H5Pset_fill_time");
  return dcpl;
}

template <class T>
void put_attr(hid_t obj, const char* name, hid_t file_type, hid_t mem_type, const T& value,
              const Checker& ck) {
  Hid sp(ck.id(H5Screate(H5S_SCALAR), "H5Screate"), H5Sclose);
  Hid at(ck.id(H5Acreate2(obj, name, file_type, sp.get(), H5P_DEFAULT, H5P_DEFAULT), name), H5Aclose);
  ck.ok(H5Awrite(at.get(), mem_type, &value), name);
}

void put_string_attr(hid_t obj, const char* name, const std::string& s, const Checker& ck) {
  // Fixed-length, null-padded UTF-8: h5py and h5dump read it as plain text. HDF5 has no zero-length strings.
  Hid t(ck.id(H5Tcopy(H5T_C_S1), "H5Tcopy"), H5Tclose);
  ck.ok(H5Tset_size(t.get(), std::max<std::size_t>(1, s.size())), "H5Tset_size");
  ck.ok(H5Tset_strpad(t.get(), H5T_STR_NULLPAD), "H5Tset_strpad");
  ck.ok(H5Tset_cset(t.get(), H5T_CSET_UTF8), "H5Tset_cset");
  std::string buf = s.empty() ? std::string(1, '\0') : s;
  Hid sp(ck.id(H5Screate(H5S_SCALAR), "H5Screate"), H5Sclose);
  Hid at(ck.id(H5Acreate2(obj, name, t.get(), sp.get(), H5P_DEFAULT, H5P_DEFAULT), name), H5Aclose);
  ck.ok(H5Awrite(at.get(), t.get(), buf.data()), name);
}

// Scratch that persists across calls: first-touch page faults, not bandwidth, dominate a fresh multi-MB
// buffer (an order of magnitude slower than writing touched memory), and a checkpoint is written many times per
// run. Calls are serialised by the caller (MPI_THREAD_SERIALIZED), so one instance
// serves.
struct Scratch {
  std::vector<std::uint32_t> where;  // row j of this rank's block is particle where[j] (< 2^32 a rank)
  std::vector<double> stage;         // one round of rows, packed for HDF5
};
Scratch& scratch() {
  static Scratch s;
  return s;
}

// Rows staged per round: 2 MiB of doubles per rank. Small enough to stay resident and reused without
// weighing on the peak memory of a small run, large enough that the per-call cost of a collective H5Dwrite (a
// few collectives) is noise; MPI-IO counts stay far below 2^31.
constexpr std::size_t kStageDoubles = std::size_t{1} << 18;

// Collective. Transfers rows [off, off + n) of a dataset of shape (N) (cols 1) or (N x cols) of 8-byte
// elements through the staging buffer, in rounds; pack(j0, j1, buf) fills rows [j0, j1) before a write,
// unpack(j0, j1, buf) consumes them after a read. All ranks make the same number of H5Dwrite/H5Dread calls,
// empty selections included, and agree after each, so a failure on one rank never strands the others in a
// collective.
template <class Pack, class Unpack>
void transfer_rows(MPI_Comm comm, hid_t dset, hid_t mem_type, int cols, std::int64_t off, std::size_t n,
                   bool write, Pack&& pack, Unpack&& unpack, const Checker& ck, const char* name) {
  const std::size_t per_round = std::max<std::size_t>(1, kStageDoubles / static_cast<std::size_t>(cols));
  long long mine = static_cast<long long>((n + per_round - 1) / per_round), rounds = 0;
  comm::check_mpi(MPI_Allreduce(&mine, &rounds, 1, MPI_LONG_LONG, MPI_MAX, comm), "checkpoint rounds");
  std::vector<double>& stage = scratch().stage;
  collectively(comm, [&] { stage.resize(std::min(n, per_round) * cols + 1); });
  Hid dxpl(ck.id(H5Pcreate(H5P_DATASET_XFER), "H5Pcreate(transfer)"), H5Pclose);
  ck.ok(H5Pset_dxpl_mpio(dxpl.get(), H5FD_MPIO_COLLECTIVE), "H5Pset_dxpl_mpio");
  // No rows anywhere: an empty contiguous dataset has no storage, and HDF5 refuses even an empty transfer to it.
  for (long long r = 0; r < rounds; ++r) {
    collectively(comm, [&] {
      const std::size_t b = std::min(n, static_cast<std::size_t>(r) * per_round);
      const std::size_t e = std::min(n, b + per_round);
      Hid fspace(ck.id(H5Dget_space(dset), "H5Dget_space"), H5Sclose);
      const hsize_t mdims[1] = {std::max<hsize_t>(1, static_cast<hsize_t>((e - b) * cols))};
      Hid mspace = ck.space(1, mdims);
      if (e > b) {
        const hsize_t start[2] = {static_cast<hsize_t>(off) + b, 0};
        const hsize_t count[2] = {e - b, static_cast<hsize_t>(cols)};
        ck.ok(H5Sselect_hyperslab(fspace.get(), H5S_SELECT_SET, start, nullptr, count, nullptr),
              "select rows");
      } else {
        ck.ok(H5Sselect_none(fspace.get()), "H5Sselect_none");
        ck.ok(H5Sselect_none(mspace.get()), "H5Sselect_none");
      }
      if (write) {
        if (e > b) pack(b, e, stage.data());
        ck.ok(H5Dwrite(dset, mem_type, mspace.get(), fspace.get(), dxpl.get(), stage.data()), name);
      } else {
        ck.ok(H5Dread(dset, mem_type, mspace.get(), fspace.get(), dxpl.get(), stage.data()), name);
        if (e > b) unpack(b, e, stage.data());
      }
    });
  }
}
inline void no_unpack(std::size_t, std::size_t, const double*) {}
inline void no_pack(std::size_t, std::size_t, double*) {}

__extension__ typedef __int128 i128;  // N * r must not overflow for any N < 2^63

inline std::int64_t block_begin(std::int64_t n, int r, int size) {
  return static_cast<std::int64_t>(static_cast<i128>(n) * r / size);
}

// ---- the write's redistribution in rounds -----------------------------------------------------------------
// When the ranks do not hold their id blocks, rows travel in rounds instead of as one full copy: in round t
// every rank sends, for every block r, its particles of the block's rows [b_r + t C, b_r + (t + 1) C), one
// MPI_Alltoallv per dataset and round (the id rides along with each field so the receiver can place it), and
// every rank writes the rows it received as one hyperslab. Extra memory per rank: a 4-byte index per local
// particle, plus one round's send, receive and staging buffers (about 3 C rows at most when the ids are
// spread over the ranks; a rank holding most of a round's rows sends more). C is the larger of kChunkBytes of
// particle rows and 1/kMinRounds of the largest block, so small systems take few large rounds and large ones
// a bounded share of their particle memory. All buffers are released at the end of the write.
constexpr std::size_t kChunkBytes = std::size_t{2} << 20;
constexpr std::size_t kMinRounds = 16;

struct RoundPlan {
  std::size_t chunk = 0, rounds = 0;  // C and R, the same on every rank
  std::vector<std::uint32_t> order;   // the local particles grouped by bucket r * R + t (block r, round t)
  std::vector<std::size_t> start;     // bucket offsets into order (P R + 1)
  std::vector<int> recv;              // recv[src * R + t]: rows src sends this rank in round t
  std::vector<double> sbuf, rbuf, stage;
};

// Collective. Groups p's particles by (block, round), exchanges the counts, and checks that every round of
// this rank's block [b, b + n) receives exactly its rows (else the ids are not unique); buffers sized for a
// round.
void plan_rounds(MPI_Comm comm, const Particles& p, std::int64_t n_total, std::int64_t b, std::size_t n,
                 std::size_t forced_chunk, RoundPlan& plan) {
  int size = 1;
  MPI_Comm_size(comm, &size);
  const std::size_t nmax = static_cast<std::size_t>((n_total + size - 1) / size);  // the largest block
  const std::size_t row_bytes = 8 * comm::record_len(p.dim);
  std::size_t c =
      forced_chunk
          ? forced_chunk
          : std::max({std::size_t{1}, kChunkBytes / row_bytes, (nmax + kMinRounds - 1) / kMinRounds});
  plan.chunk = c = std::min(c, std::max<std::size_t>(1, nmax));
  const std::size_t R = plan.rounds = (nmax + c - 1) / c, nb = static_cast<std::size_t>(size) * R;
  std::vector<int> sent;
  collectively(comm, [&] {
    if (p.nlocal > UINT32_MAX || c > static_cast<std::size_t>(INT_MAX))
      throw IOError("write_checkpoint: too many particles on one rank (" + std::to_string(p.nlocal) + ")");
    // (block, round) of an id: the block whose [N r / P, N (r + 1) / P) holds it and the round within, both from
    // floating-point guesses corrected exactly against the block starts and C (two passes over the particles:
    // a 128-bit division and a division by C per id would be most of the plan's time)
    std::vector<u64> first(static_cast<std::size_t>(size) + 1);
    for (int r = 0; r <= size; ++r) first[static_cast<std::size_t>(r)] = static_cast<u64>(block_begin(n_total, r, size));
    const double per_id = static_cast<double>(size) / static_cast<double>(n_total), per_row = 1.0 / static_cast<double>(c);
    auto bucket = [&](u64 id) {
      int r = std::min(size - 1, static_cast<int>(static_cast<double>(id) * per_id));
      while (r > 0 && first[static_cast<std::size_t>(r)] > id) --r;
      while (r + 1 < size && first[static_cast<std::size_t>(r) + 1] <= id) ++r;
      const u64 off = id - first[static_cast<std::size_t>(r)];
      u64 t = static_cast<u64>(static_cast<double>(off) * per_row);
      while (t > 0 && t * c > off) --t;
      while ((t + 1) * c <= off) ++t;
      return static_cast<std::size_t>(r) * R + static_cast<std::size_t>(t);
    };
    plan.start.assign(nb + 1, 0);
    for (std::size_t i = 0; i < p.nlocal; ++i) ++plan.start[bucket(p.id[i]) + 1];
    for (std::size_t k = 0; k < nb; ++k)
      if (plan.start[k + 1] > c)  // more than C particles in C rows
        throw InputError("write_checkpoint: particle ids are not unique (" +
                         std::to_string(plan.start[k + 1]) + " particles of this rank fall in " +
                         std::to_string(c) + " rows)");
    sent.resize(nb);
    for (std::size_t k = 0; k < nb; ++k) {
      sent[k] = static_cast<int>(plan.start[k + 1]);
      plan.start[k + 1] += plan.start[k];
    }
    std::vector<std::size_t> fill(plan.start.begin(), plan.start.end() - 1);
    plan.order.resize(p.nlocal);
    for (std::size_t i = 0; i < p.nlocal; ++i)
      plan.order[fill[bucket(p.id[i])]++] = static_cast<std::uint32_t>(i);
    plan.recv.resize(nb);
  });
  comm::check_mpi(MPI_Alltoall(sent.data(), static_cast<int>(R), MPI_INT, plan.recv.data(),
                               static_cast<int>(R), MPI_INT, comm),
                  "checkpoint round counts");
  collectively(comm, [&] {
    std::size_t total = 0, max_send = 0, max_recv = 0;
    bool uneven = false;
    for (std::size_t t = 0; t < R; ++t) {
      std::size_t got = 0, put = 0;
      for (int r = 0; r < size; ++r) {
        got += static_cast<std::size_t>(plan.recv[r * R + t]);
        put += static_cast<std::size_t>(sent[r * R + t]);
      }
      uneven = uneven || got != std::min(n, (t + 1) * c) - std::min(n, t * c);
      total += got;
      max_send = std::max(max_send, put);
      max_recv = std::max(max_recv, got);
    }
    if (total != n || uneven)
      throw InputError("write_checkpoint: particle ids are not unique (" + std::to_string(total) +
                       " particles fall in the id block [" + std::to_string(b) + ", " +
                       std::to_string(b + static_cast<std::int64_t>(n)) + ")" +
                       (total == n ? ", unevenly over its rounds)" : ")"));
    const std::size_t rec = 1 + static_cast<std::size_t>(p.dim);
    plan.sbuf.resize(max_send * rec + 1);
    plan.rbuf.resize(max_recv * rec + 1);
    plan.stage.resize(max_recv * static_cast<std::size_t>(p.dim) + 1);
  });
}

// Collective. Writes rows [b, b + n) (this rank's block) of dset in plan's rounds; field null: the ids, which
// come first and prove each row is received once.
void write_rows_in_rounds(MPI_Comm comm, hid_t dset, hid_t mem_type, int cols, const Particles& p,
                          const std::array<std::vector<double>, 3>* field, RoundPlan& plan, std::int64_t b,
                          std::size_t n, const Checker& ck, const char* name) {
  int size = 1;
  MPI_Comm_size(comm, &size);
  const std::size_t R = plan.rounds, C = plan.chunk, rec = field ? 1 + static_cast<std::size_t>(cols) : 1;
  MPI_Datatype row_type;
  comm::check_mpi(MPI_Type_contiguous(static_cast<int>(rec), MPI_DOUBLE, &row_type), "checkpoint row type");
  comm::check_mpi(MPI_Type_commit(&row_type), "checkpoint row type");
  struct FreeType {
    MPI_Datatype* t;
    ~FreeType() { MPI_Type_free(t); }
  } free_type{&row_type};
  std::vector<int> scount(size), sdisp(size), rcount(size), rdisp(size);
  Hid dxpl;
  collectively(comm, [&] {
    dxpl = Hid(ck.id(H5Pcreate(H5P_DATASET_XFER), "H5Pcreate(transfer)"), H5Pclose);
    ck.ok(H5Pset_dxpl_mpio(dxpl.get(), H5FD_MPIO_COLLECTIVE), "H5Pset_dxpl_mpio");
  });
  constexpr u64 kEmpty = ~u64{0};  // no id is 2^64 - 1 (ids < N < 2^63)
  for (std::size_t t = 0; t < R; ++t) {
    int s = 0, g = 0;
    for (int r = 0; r < size; ++r) {
      const std::size_t k = static_cast<std::size_t>(r) * R + t;
      scount[r] = static_cast<int>(plan.start[k + 1] - plan.start[k]);
      sdisp[r] = s;
      s += scount[r];
      rcount[r] = plan.recv[static_cast<std::size_t>(r) * R + t];
      rdisp[r] = g;
      g += rcount[r];
    }
    double* out = plan.sbuf.data();
    for (int r = 0; r < size; ++r) {
      const std::size_t k = static_cast<std::size_t>(r) * R + t;
      for (std::size_t j = plan.start[k]; j < plan.start[k + 1]; ++j, out += rec) {
        const std::size_t i = plan.order[j];
        std::memcpy(out, &p.id[i], 8);
        if (field)
          for (int c = 0; c < cols; ++c) out[1 + c] = (*field)[c][i];
      }
    }
    comm::check_mpi(MPI_Alltoallv(plan.sbuf.data(), scount.data(), sdisp.data(), row_type, plan.rbuf.data(),
                                  rcount.data(), rdisp.data(), row_type, comm),
                    "checkpoint rows");
    collectively(comm, [&] {
      const std::size_t r0 = std::min(n, t * C), r1 = std::min(n, (t + 1) * C), rows = r1 - r0;
      const u64 base = static_cast<u64>(b) + r0;
      double* stage = plan.stage.data();
      if (!field)
        for (std::size_t j = 0; j < rows; ++j) std::memcpy(&stage[j], &kEmpty, 8);
      for (std::size_t q = 0; q < static_cast<std::size_t>(g); ++q) {
        const double* in = &plan.rbuf[q * rec];
        u64 id;
        std::memcpy(&id, in, 8);
        const std::size_t j = static_cast<std::size_t>(id - base);
        if (id < base || j >= rows) ck.fail("row of id " + std::to_string(id) + " sent to the wrong round");
        if (!field) {
          u64 had;
          std::memcpy(&had, &stage[j], 8);
          if (had != kEmpty)
            throw InputError("write_checkpoint: particle ids are not unique (id " + std::to_string(id) +
                             " appears twice)");
          stage[j] = in[0];
        } else {
          for (int c = 0; c < cols; ++c) stage[j * static_cast<std::size_t>(cols) + c] = in[1 + c];
        }
      }
      Hid fspace(ck.id(H5Dget_space(dset), "H5Dget_space"), H5Sclose);
      const hsize_t mdims[1] = {std::max<hsize_t>(1, static_cast<hsize_t>(rows * cols))};
      Hid mspace = ck.space(1, mdims);
      if (rows > 0) {
        const hsize_t start[2] = {static_cast<hsize_t>(b) + r0, 0};
        const hsize_t count[2] = {rows, static_cast<hsize_t>(cols)};
        ck.ok(H5Sselect_hyperslab(fspace.get(), H5S_SELECT_SET, start, nullptr, count, nullptr),
              "select rows");
      } else {
        ck.ok(H5Sselect_none(fspace.get()), "H5Sselect_none");
        ck.ok(H5Sselect_none(mspace.get()), "H5Sselect_none");
      }
      ck.ok(H5Dwrite(dset, mem_type, mspace.get(), fspace.get(), dxpl.get(), stage), name);
    });
  }
}

void fsync_path(const std::string& path, const Checker& ck) {
  int fd = ::open(path.c_str(), O_RDONLY);
  if (fd < 0) ck.fail("open " + path + " for fsync: " + std::strerror(errno));
  int rc = ::fsync(fd);
  int err = errno;
  ::close(fd);
  if (rc != 0) ck.fail("fsync " + path + ": " + std::strerror(err));
}

}  // namespace

std::string checkpoint_name(std::int64_t step) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "checkpoint_%010lld.h5", static_cast<long long>(step));
  return buf;
}

std::vector<std::pair<std::int64_t, std::string>> list_checkpoints(const std::string& dir) {
  std::vector<std::pair<std::int64_t, std::string>> out;
  std::error_code ec;
  fs::directory_iterator it(dir, ec), end;
  for (; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    const std::string pre = "checkpoint_", suf = ".h5";
    if (name.size() < pre.size() + suf.size() + 1 || name.compare(0, pre.size(), pre) != 0 ||
        name.compare(name.size() - suf.size(), suf.size(), suf) != 0)
      continue;
    const std::string digits = name.substr(pre.size(), name.size() - pre.size() - suf.size());
    if (digits.size() > 18 ||
        !std::all_of(digits.begin(), digits.end(), [](char c) { return c >= '0' && c <= '9'; }))
      continue;
    std::error_code ec2;
    if (!it->is_regular_file(ec2)) continue;
    out.emplace_back(std::stoll(digits), it->path().string());
  }
  std::sort(out.begin(), out.end());
  return out;
}

std::string newest_checkpoint(const std::string& dir) {
  auto all = list_checkpoints(dir);
  return all.empty() ? std::string() : all.back().second;
}

// ---- write ------------------------------------------------------------------------------------------------
std::string write_checkpoint(MPI_Comm comm, const std::string& dir, const Particles& p,
                             const CheckpointMeta& meta_in, int keep, const CheckpointWriteOptions& opt) {
  QuietHdf5 quiet;
  int rank = 0, size = 1;
  MPI_Comm_rank(comm, &rank);
  MPI_Comm_size(comm, &size);
  CheckpointMeta meta = meta_in;
  meta.format_version = kCheckpointFormatVersion;  // the build writes the format it implements
  const std::string final_path = (fs::path(dir) / checkpoint_name(meta.step)).string();
  const std::string tmp_path = final_path + ".tmp";
  const Checker ck{"write_checkpoint " + final_path + ": ", false};
  const std::int64_t n_total = meta.particles;

  // 1. Local validation, before any communication that depends on it.
  collectively(comm, [&] {
    if (meta.step < 0) throw InputError("write_checkpoint: negative step " + std::to_string(meta.step));
    if (p.dim != 2 && p.dim != 3) throw InputError("write_checkpoint: dimension " + std::to_string(p.dim));
    if (meta.dim != p.dim)
      throw InputError("write_checkpoint: meta.dim " + std::to_string(meta.dim) +
                       " but particles have dimension " + std::to_string(p.dim));
    for (std::size_t i = 0; i < p.nlocal; ++i)
      if (p.id[i] >= static_cast<u64>(n_total))
        throw InputError("write_checkpoint: particle id " + std::to_string(p.id[i]) + " outside [0, " +
                         std::to_string(n_total) + ")");
  });
  std::int64_t counted = 0;
  comm::exscan(comm, static_cast<std::int64_t>(p.nlocal), &counted);
  if (counted != n_total)
    throw InputError("write_checkpoint: meta.particles = " + std::to_string(n_total) +
                     " but the ranks hold " +
                     std::to_string(counted));  // same values on every rank, so every rank throws

  // 2. Every rank takes the contiguous id block [b, e). When the ranks hold their blocks already (one rank;
  // or right after a restart, before migration) each writes its own particles, else the rows travel in
  // rounds.
  const std::int64_t b = block_begin(n_total, rank, size), e = block_begin(n_total, rank + 1, size);
  const std::size_t n = static_cast<std::size_t>(e - b);
  const int d = p.dim;
  Scratch& s = scratch();
  int in_blocks = p.nlocal == n, all_in_blocks = 0;
  for (std::size_t i = 0; i < p.nlocal && in_blocks; ++i)
    in_blocks = p.id[i] >= static_cast<u64>(b) && p.id[i] < static_cast<u64>(e);
  comm::check_mpi(MPI_Allreduce(&in_blocks, &all_in_blocks, 1, MPI_INT, MPI_MIN, comm), "write_checkpoint");
  const bool in_rounds = !all_in_blocks || opt.chunk_rows > 0;
  RoundPlan plan;
  if (in_rounds) {
    plan_rounds(comm, p, n_total, b, n, opt.chunk_rows, plan);
  } else {
    // Row j of the block is particle where[j]: an O(n) sort that also proves the ids unique and complete.
    collectively(comm, [&] {
      constexpr std::uint32_t kNone = UINT32_MAX;
      if (n >= kNone)
        throw IOError("write_checkpoint: too many particles on one rank (" + std::to_string(n) + ")");
      s.where.assign(n, kNone);
      for (std::size_t i = 0; i < n; ++i) {
        const std::size_t j = static_cast<std::size_t>(p.id[i] - static_cast<u64>(b));
        if (s.where[j] != kNone)
          throw InputError("write_checkpoint: particle ids are not unique (id " + std::to_string(p.id[i]) +
                           " appears twice)");
        s.where[j] = static_cast<std::uint32_t>(i);
      }
    });
  }
  if (opt.rounds) *opt.rounds = in_rounds ? static_cast<long long>(plan.rounds) : 0;
  const std::uint32_t* where = s.where.data();
  // The sum of the particles' hashes does not depend on where they are, so it is taken before they move.
  const u64 checksum = global_checksum(comm, particle_hash_sum(p, p.nlocal, nullptr), meta);

  // 3. The temporary file; any failure from here on removes it and leaves the final name alone.
  const bool inject_failure = opt.fail_half_way;
  const double stall = opt.stall_seconds > 0 ? opt.stall_seconds : 0.0;
  try {
    collectively(comm, [&] {
      if (rank == 0 && !dir.empty()) {  // "" is the working directory
        std::error_code ec;
        fs::create_directories(dir, ec);
        if (ec) ck.fail("cannot create directory " + dir + ": " + ec.message());
      }
    });
    Hid file;
    collectively(comm, [&] {
      Hid fapl = make_fapl(comm, ck, true);
      file = Hid(ck.id(H5Fcreate(tmp_path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl.get()), "H5Fcreate"),
                 H5Fclose);
    });
    collectively(comm, [&] {
      hid_t root = file.get();
      put_string_attr(root, "creator", "granular", ck);
      put_attr(root, "format_version", H5T_STD_I32LE, H5T_NATIVE_INT, meta.format_version, ck);
      put_attr(root, "step", H5T_STD_I64LE, H5T_NATIVE_INT64, meta.step, ck);
      put_attr(root, "time", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, meta.time, ck);
      put_attr(root, "box", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, meta.box, ck);
      put_attr(root, "dimension", H5T_STD_I32LE, H5T_NATIVE_INT, meta.dim, ck);
      put_attr(root, "particles", H5T_STD_I64LE, H5T_NATIVE_INT64, meta.particles, ck);
      put_string_attr(root, "scene", meta.scene_toml, ck);
      put_attr(root, "seed", H5T_STD_U64LE, H5T_NATIVE_UINT64, meta.seed, ck);
      put_attr(root, "rebuilds", H5T_STD_I64LE, H5T_NATIVE_INT64, meta.rebuilds, ck);
      put_attr(root, "checksum", H5T_STD_U64LE, H5T_NATIVE_UINT64, checksum, ck);
    });
    Hid group;
    collectively(comm, [&] {
      Hid gcpl(ck.id(H5Pcreate(H5P_GROUP_CREATE), "H5Pcreate(group create)"), H5Pclose);
      ck.ok(H5Pset_obj_track_times(gcpl.get(), false), "H5Pset_obj_track_times");
      group = Hid(ck.id(H5Gcreate2(file.get(), "particles", H5P_DEFAULT, gcpl.get(), H5P_DEFAULT),
                        "create /particles"),
                  H5Gclose);
    });
    const Item items[] = {{"id", H5T_STD_U64LE, H5T_NATIVE_UINT64, 1, nullptr},
                          {"position", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, d, &p.x},
                          {"velocity", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, d, &p.v},
                          {"acceleration", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, d, &p.a}};
    int written = 0;
    for (const Item& it : items) {
      const std::string what = std::string("write /particles/") + it.name;
      Hid dset;
      collectively(comm, [&] {
        const hsize_t dims[2] = {static_cast<hsize_t>(n_total), static_cast<hsize_t>(it.cols)};
        Hid sp = ck.space(it.cols == 1 ? 1 : 2, dims);
        Hid dcpl = make_dcpl(ck);
        dset = Hid(ck.id(H5Dcreate2(group.get(), it.name, it.file_type, sp.get(), H5P_DEFAULT, dcpl.get(),
                                    H5P_DEFAULT),
                         what.c_str()),
                   H5Dclose);
      });
      auto pack = [&](std::size_t j0, std::size_t j1, double* buf) {
        if (!it.field) {
          for (std::size_t j = j0; j < j1; ++j) std::memcpy(&buf[j - j0], &p.id[where[j]], 8);
          return;
        }
        const auto& f = *it.field;
        for (std::size_t j = j0; j < j1; ++j)
          for (int k = 0; k < d; ++k) buf[(j - j0) * d + k] = f[k][where[j]];
      };
      if (in_rounds)
        write_rows_in_rounds(comm, dset.get(), it.mem_type, it.cols, p, it.field, plan, b, n, ck,
                             what.c_str());
      else
        transfer_rows(comm, dset.get(), it.mem_type, it.cols, b, n, true, pack, no_unpack, ck, what.c_str());
      if (written + 1 == 2 && stall > 0) std::this_thread::sleep_for(std::chrono::duration<double>(stall));
      if (++written == 2 && inject_failure)
        collectively(comm, [&] {
          ck.fail(
              "injected failure after writing /particles/id and /particles/position "
              "(the fail_half_way test hook is set)");
        });
    }
    group = Hid();
    collectively(comm, [&] {
      ck.ok(H5Fflush(file.get(), H5F_SCOPE_GLOBAL), "H5Fflush");
      ck.ok(file.close(), "H5Fclose");
    });
    // 4. Durable, then visible: fsync the data, rename, fsync the directory so the rename itself survives a
    // crash.
    collectively(comm, [&] {
      if (rank != 0) return;
      fsync_path(tmp_path, ck);
      if (std::rename(tmp_path.c_str(), final_path.c_str()) != 0)
        ck.fail("rename " + tmp_path + " -> " + final_path + ": " + std::strerror(errno));
      fsync_path(
          fs::path(final_path).parent_path().empty() ? "." : fs::path(final_path).parent_path().string(), ck);
    });
  } catch (...) {
    if (rank == 0) {
      std::error_code ec;
      fs::remove(tmp_path, ec);
    }
    throw;
  }

  // 5. Retention: keep the newest `keep` of those up to this step. One past this step is not this state's
  // history (a later state left by the run this one continues), so it is never removed here, and neither is the
  // file just written.
  collectively(comm, [&] {
    if (rank != 0 || keep <= 0) return;
    auto all = list_checkpoints(dir);
    all.erase(std::remove_if(all.begin(), all.end(), [&](const auto& c) { return c.first > meta.step; }), all.end());
    for (std::size_t i = 0; i + static_cast<std::size_t>(keep) < all.size(); ++i) {
      std::error_code ec;
      fs::remove(all[i].second, ec);
      if (ec)
        ck.fail("checkpoint written, but removing the old " + all[i].second + " failed: " + ec.message());
    }
  });
  return final_path;
}

// ---- read -------------------------------------------------------------------------------------------------
namespace {

// Reads a scalar numeric attribute, converted to T by HDF5; checks it exists, is scalar and of the right
// class.
template <class T>
T get_attr(hid_t obj, const char* name, hid_t mem_type, H5T_class_t cls, const Checker& ck) {
  htri_t ex = H5Aexists(obj, name);
  if (ex < 0)
    ck.fail(std::string("cannot look up attribute '") + name + "' (" + innermost(h5_errors()) + ")");
  if (ex == 0) ck.fail(std::string("missing attribute '") + name + "'");
  Hid at(ck.id(H5Aopen(obj, name, H5P_DEFAULT), name), H5Aclose);
  Hid ty(ck.id(H5Aget_type(at.get()), name), H5Tclose);
  Hid sp(ck.id(H5Aget_space(at.get()), name), H5Sclose);
  if (H5Tget_class(ty.get()) != cls || H5Sget_simple_extent_npoints(sp.get()) != 1)
    ck.fail(std::string("attribute '") + name + "' has the wrong type or shape");
  T v{};
  ck.ok(H5Aread(at.get(), mem_type, &v), (std::string("read attribute '") + name + "'").c_str());
  return v;
}

std::string get_string_attr(hid_t obj, const char* name, const Checker& ck) {
  htri_t ex = H5Aexists(obj, name);
  if (ex < 0)
    ck.fail(std::string("cannot look up attribute '") + name + "' (" + innermost(h5_errors()) + ")");
  if (ex == 0) ck.fail(std::string("missing attribute '") + name + "'");
  Hid at(ck.id(H5Aopen(obj, name, H5P_DEFAULT), name), H5Aclose);
  Hid ty(ck.id(H5Aget_type(at.get()), name), H5Tclose);
  Hid sp(ck.id(H5Aget_space(at.get()), name), H5Sclose);
  if (H5Tget_class(ty.get()) != H5T_STRING || H5Tis_variable_str(ty.get()) != 0 ||
      H5Sget_simple_extent_npoints(sp.get()) != 1)
    ck.fail(std::string("attribute '") + name + "' is not a fixed-length string");
  const std::size_t len = H5Tget_size(ty.get());
  std::string s(len, '\0');
  ck.ok(H5Aread(at.get(), ty.get(), s.data()), (std::string("read attribute '") + name + "'").c_str());
  s.resize(std::strlen(s.c_str()));  // null padding (or terminator) off
  return s;
}

// Opens /particles/<name>, checks it is (rows) or (rows x cols) of an 8-byte type of class cls.
Hid open_dataset(hid_t file, const char* name, H5T_class_t cls, std::int64_t rows, int cols,
                 const Checker& ck) {
  const std::string path = std::string("/particles/") + name;
  Hid ds(ck.id(H5Dopen2(file, path.c_str(), H5P_DEFAULT), path.c_str()), H5Dclose);
  Hid ty(ck.id(H5Dget_type(ds.get()), path.c_str()), H5Tclose);
  if (H5Tget_class(ty.get()) != cls || H5Tget_size(ty.get()) != 8)
    ck.fail(path + " has the wrong type (expected " + (cls == H5T_FLOAT ? "float64" : "uint64") + ")");
  if (cls == H5T_INTEGER && H5Tget_sign(ty.get()) != H5T_SGN_NONE)
    ck.fail(path + " is signed (expected uint64)");
  Hid sp(ck.id(H5Dget_space(ds.get()), path.c_str()), H5Sclose);
  const int nd = H5Sget_simple_extent_ndims(sp.get());
  hsize_t dims[2] = {0, 0};
  const int want = cols == 1 ? 1 : 2;
  if (nd != want || H5Sget_simple_extent_dims(sp.get(), dims, nullptr) != want ||
      dims[0] != static_cast<hsize_t>(rows) || (want == 2 && dims[1] != static_cast<hsize_t>(cols))) {
    std::ostringstream os;
    os << path << " has shape (";
    for (int k = 0; k < std::max(nd, 0) && k < 2; ++k) os << (k ? " x " : "") << dims[k];
    os << "), expected (" << rows;
    if (want == 2) os << " x " << cols;
    os << ")";
    ck.fail(os.str());
  }
  return ds;
}

}  // namespace

CheckpointMeta read_checkpoint(MPI_Comm comm, const std::string& path, Particles& p) {
  QuietHdf5 quiet;
  int rank = 0, size = 1;
  MPI_Comm_rank(comm, &rank);
  MPI_Comm_size(comm, &size);
  const Checker ck{"checkpoint " + path + ": ", true};

  collectively(comm, [&] {
    std::error_code ec;
    if (!fs::exists(path, ec)) ck.fail("no such file");
    if (!fs::is_regular_file(path, ec)) ck.fail("not a regular file");
    if (H5Fis_hdf5(path.c_str()) <= 0) {
      h5_errors();
      ck.fail("not an HDF5 file");
    }
  });
  Hid file;
  collectively(comm, [&] {
    Hid fapl = make_fapl(comm, ck, false);
    hid_t f = H5Fopen(path.c_str(), H5F_ACC_RDONLY, fapl.get());
    if (f < 0) {
      auto errs = h5_errors();
      for (const auto& m : errs)
        if (m.find("truncated") != std::string::npos) ck.fail("truncated (HDF5: " + m + ")");
      ck.fail("cannot be opened as HDF5 (" + innermost(errs) + ")");
    }
    file = Hid(f, H5Fclose);
  });

  CheckpointMeta m;
  u64 stored_checksum = 0;
  collectively(comm, [&] {
    for (const char* link : {"/particles", "/particles/id", "/particles/position", "/particles/velocity",
                             "/particles/acceleration"}) {
      htri_t ex = H5Lexists(file.get(), link, H5P_DEFAULT);
      if (ex < 0) h5_errors();
      // without the group, name the dataset that identifies a checkpoint
      if (ex <= 0)
        ck.fail(std::string("not a granular checkpoint (no ") +
                (ex < 0 || std::strcmp(link, "/particles") == 0 ? "/particles/id" : link) + ")");
    }
    if (H5Aexists(file.get(), "creator") <= 0) {
      h5_errors();
      ck.fail("not a granular checkpoint (no creator attribute)");
    }
    const std::string creator = get_string_attr(file.get(), "creator", ck);
    if (creator != "granular") ck.fail("not a granular checkpoint (creator is '" + creator + "')");
    m.format_version = get_attr<int>(file.get(), "format_version", H5T_NATIVE_INT, H5T_INTEGER, ck);
    if (m.format_version > kCheckpointFormatVersion)
      ck.fail("format version " + std::to_string(m.format_version) + " is newer than this build's " +
              std::to_string(kCheckpointFormatVersion));
    if (m.format_version < 1) ck.fail("invalid format version " + std::to_string(m.format_version));
    m.step = get_attr<std::int64_t>(file.get(), "step", H5T_NATIVE_INT64, H5T_INTEGER, ck);
    m.time = get_attr<double>(file.get(), "time", H5T_NATIVE_DOUBLE, H5T_FLOAT, ck);
    m.box = get_attr<double>(file.get(), "box", H5T_NATIVE_DOUBLE, H5T_FLOAT, ck);
    m.dim = get_attr<int>(file.get(), "dimension", H5T_NATIVE_INT, H5T_INTEGER, ck);
    m.particles = get_attr<std::int64_t>(file.get(), "particles", H5T_NATIVE_INT64, H5T_INTEGER, ck);
    m.scene_toml = get_string_attr(file.get(), "scene", ck);
    m.seed = get_attr<u64>(file.get(), "seed", H5T_NATIVE_UINT64, H5T_INTEGER, ck);
    m.rebuilds = get_attr<std::int64_t>(file.get(), "rebuilds", H5T_NATIVE_INT64, H5T_INTEGER, ck);
    stored_checksum = get_attr<u64>(file.get(), "checksum", H5T_NATIVE_UINT64, H5T_INTEGER, ck);
    if (m.dim != 2 && m.dim != 3) ck.fail("dimension " + std::to_string(m.dim) + " is not 2 or 3");
    if (m.particles < 0) ck.fail("negative particle count " + std::to_string(m.particles));
  });

  const int d = m.dim;
  const std::int64_t b = block_begin(m.particles, rank, size), e = block_begin(m.particles, rank + 1, size);
  const std::size_t n = static_cast<std::size_t>(e - b);
  // Straight into p, reusing its buffers (its content is replaced; on an error it is left unspecified).
  collectively(comm, [&] {  // allocation may fail on one rank only
    p.dim = d;
    p.nlocal = p.nghost = 0;
    p.reserve_total(n);
    for (int k = 0; k < d; ++k)  // p may have held a 2D system with room for n
      for (auto* f : {&p.x[k], &p.v[k], &p.a[k]})
        if (f->size() < p.id.size()) f->resize(p.id.size());
  });
  struct Item {
    const char* name;
    H5T_class_t cls;
    hid_t mem_type;
    int cols;
    std::array<std::vector<double>, 3>* field;  // null: the ids
  };
  const Item items[] = {{"id", H5T_INTEGER, H5T_NATIVE_UINT64, 1, nullptr},
                        {"position", H5T_FLOAT, H5T_NATIVE_DOUBLE, d, &p.x},
                        {"velocity", H5T_FLOAT, H5T_NATIVE_DOUBLE, d, &p.v},
                        {"acceleration", H5T_FLOAT, H5T_NATIVE_DOUBLE, d, &p.a}};
  for (const Item& it : items) {
    Hid ds;
    collectively(comm, [&] { ds = open_dataset(file.get(), it.name, it.cls, m.particles, it.cols, ck); });
    const std::string what = std::string("read /particles/") + it.name;
    auto unpack = [&](std::size_t j0, std::size_t j1, const double* buf) {
      if (!it.field) {
        std::memcpy(&p.id[j0], buf, (j1 - j0) * 8);
        return;
      }
      auto& f = *it.field;
      for (std::size_t j = j0; j < j1; ++j)
        for (int k = 0; k < d; ++k) f[k][j] = buf[(j - j0) * d + k];
    };
    transfer_rows(comm, ds.get(), it.mem_type, it.cols, b, n, false, no_pack, unpack, ck, what.c_str());
  }
  collectively(comm, [&] { ck.ok(file.close(), "H5Fclose"); });

  const u64 computed = global_checksum(comm, particle_hash_sum(p, n, nullptr), m);
  if (computed != stored_checksum)  // the same on every rank
    throw InputError(ck.prefix + "checksum mismatch (stored " + hex(stored_checksum) + ", data give " +
                     hex(computed) + ")");
  collectively(comm, [&] {
    for (std::size_t i = 0; i < n; ++i)
      if (p.id[i] != static_cast<u64>(b) + i)
        ck.fail("ids are not 0..N-1 in order (row " + std::to_string(b + static_cast<std::int64_t>(i)) +
                " holds id " + std::to_string(p.id[i]) + ")");
  });
  // A valid checksum proves the file is what was written, not that the state is one the engine can continue:
  // every position must be finite and inside [0, box) (the engine keeps them wrapped), every velocity and
  // acceleration finite. The lowest failing rank's message (its first bad particle) goes to every rank.
  collectively(comm, [&] {
    if (!(std::isfinite(m.box) && m.box > 0)) ck.fail(fmt::format("box = {} is not a positive length", m.box));
    const char* names[] = {"position", "velocity", "acceleration"};
    for (std::size_t i = 0; i < n; ++i)
      for (int f = 0; f < 3; ++f) {
        const auto& field = f == 0 ? p.x : f == 1 ? p.v : p.a;
        for (int k = 0; k < d; ++k) {
          const std::string what = value_problem(names[f], k, field[k][i], m.box, f == 0);
          if (!what.empty()) ck.fail(fmt::format("particle {}: {}", p.id[i], what));
        }
      }
  });
  p.nlocal = n;
  p.nghost = 0;
  return m;
}

// ---- snapshot ---------------------------------------------------------------------------------------------
void write_snapshot(MPI_Comm comm, const std::string& path, const Particles& p, const double* lo,
                    const double* hi, double t) {
  QuietHdf5 quiet;
  int rank = 0;
  MPI_Comm_rank(comm, &rank);
  const Checker ck{"write_snapshot " + path + ": ", false};
  const int d = p.dim;
  std::vector<std::size_t> sel;  // indices of the particles inside the box
  for (std::size_t i = 0; i < p.nlocal; ++i) {
    bool in = true;
    if (lo && hi)
      for (int k = 0; k < d; ++k) in = in && p.x[k][i] >= lo[k] && p.x[k][i] < hi[k];
    if (in) sel.push_back(i);
  }
  std::int64_t m = 0;
  const std::int64_t off = comm::exscan(comm, static_cast<std::int64_t>(sel.size()), &m);

  Hid file;
  collectively(comm, [&] {
    Hid fapl = make_fapl(comm, ck, true);
    file = Hid(ck.id(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl.get()), "H5Fcreate"), H5Fclose);
  });
  collectively(comm, [&] {
    put_attr(file.get(), "time", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, t, ck);
    put_attr(file.get(), "dimension", H5T_STD_I32LE, H5T_NATIVE_INT, d, ck);
    put_string_attr(file.get(), "creator", "granular", ck);
  });
  const Item items[] = {{"id", H5T_STD_U64LE, H5T_NATIVE_UINT64, 1, nullptr},
                        {"position", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, d, &p.x},
                        {"velocity", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, d, &p.v}};
  for (const Item& it : items) {
    const std::string what = std::string("write /") + it.name;
    Hid dset;
    collectively(comm, [&] {
      const hsize_t dims[2] = {static_cast<hsize_t>(m), static_cast<hsize_t>(it.cols)};
      Hid sp = ck.space(it.cols == 1 ? 1 : 2, dims);
      Hid dcpl = make_dcpl(ck);
      dset = Hid(
          ck.id(H5Dcreate2(file.get(), it.name, it.file_type, sp.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
                what.c_str()),
          H5Dclose);
    });
    auto pack = [&](std::size_t j0, std::size_t j1, double* buf) {
      if (!it.field) {
        for (std::size_t j = j0; j < j1; ++j) std::memcpy(&buf[j - j0], &p.id[sel[j]], 8);
        return;
      }
      const auto& f = *it.field;
      for (std::size_t j = j0; j < j1; ++j)
        for (int k = 0; k < d; ++k) buf[(j - j0) * d + k] = f[k][sel[j]];
    };
    transfer_rows(comm, dset.get(), it.mem_type, it.cols, off, sel.size(), true, pack, no_unpack, ck,
                  what.c_str());
  }
  collectively(comm, [&] { ck.ok(file.close(), "H5Fclose"); });

  // XDMF 3 light data beside the heavy data; it names the HDF5 file relative to itself, so the pair can move.
  collectively(comm, [&] {
    if (rank != 0) return;
    const std::string h5name = fs::path(path).filename().string();
    std::ofstream x(path + ".xdmf");
    x.precision(17);
    x << "<?xml version=\"1.0\" ?>\n"
      << "<Xdmf Version=\"3.0\">\n <Domain>\n  <Grid Name=\"particles\" GridType=\"Uniform\">\n"
      << "   <Time Value=\"" << t << "\"/>\n"
      << "   <Topology TopologyType=\"Polyvertex\" NumberOfElements=\"" << m << "\" NodesPerElement=\"1\"/>\n"
      << "   <Geometry GeometryType=\"" << (d == 3 ? "XYZ" : "XY") << "\">\n"
      << "    <DataItem Dimensions=\"" << m << " " << d
      << "\" NumberType=\"Float\" Precision=\"8\" Format=\"HDF\">" << h5name
      << ":/position</DataItem>\n   </Geometry>\n"
      << "   <Attribute Name=\"velocity\" AttributeType=\"Vector\" Center=\"Node\">\n"
      << "    <DataItem Dimensions=\"" << m << " " << d
      << "\" NumberType=\"Float\" Precision=\"8\" Format=\"HDF\">" << h5name
      << ":/velocity</DataItem>\n   </Attribute>\n"
      << "   <Attribute Name=\"id\" AttributeType=\"Scalar\" Center=\"Node\">\n"
      << "    <DataItem Dimensions=\"" << m << "\" NumberType=\"UInt\" Precision=\"8\" Format=\"HDF\">"
      << h5name << ":/id</DataItem>\n   </Attribute>\n"
      << "  </Grid>\n </Domain>\n</Xdmf>\n";
    x.close();
    if (!x) ck.fail("cannot write " + path + ".xdmf");
  });
}

}  // namespace granular
