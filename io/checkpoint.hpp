// Checkpoint and restart in parallel HDF5, plus particle snapshots for viewing.
//
// File layout (format version 1; docs/REFERENCE.md describes it for users). Particles are stored in id order, so the file does not
// depend on the rank count that wrote it (bit for bit: object modification times are not recorded):
//   /particles/id            uint64   (N)
//   /particles/position      float64  (N x d)
//   /particles/velocity      float64  (N x d)
//   /particles/acceleration  float64  (N x d)   needed for a bitwise-exact velocity-Verlet restart
//   root attributes: creator = "granular", format_version (int32), step (int64), time (float64), box
//   (float64), dimension (int32), particles (int64), scene (string), seed (uint64), rebuilds (int64),
//   checksum (uint64).
//
// checksum = mix(S ^ mix(M)), with mix the splitmix64 finaliser,
//   S = sum over particles (mod 2^64) of h_i, h_i = mix(id_i + G), then h_i = mix(h_i ^ w) for each 64-bit
//   word w
//       of x_0..x_{d-1}, v_0..v_{d-1}, a_0..a_{d-1} in that order (the IEEE bits), G = 0x9e3779b97f4a7c15;
//   M = the same chain over format_version, step, time bits, box bits, dimension, particles, seed, rebuilds,
//       then the scene's bytes in 8-byte little-endian words (the last one zero-padded), then the scene
//       length.
// An integer sum of per-particle hashes is associative and commutative, so ranks compute S exactly in
// parallel in any order. tests/test_checkpoint_layout.py recomputes it with numpy from the file alone.
#pragma once
#include <mpi.h>

#include <cstddef>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "kernels/errors.hpp"
#include "kernels/particles.hpp"

namespace granular {

inline constexpr int kCheckpointFormatVersion = 1;

struct CheckpointMeta {
  std::int64_t step = 0;
  double time = 0;
  int dim = 3;
  double box = 0;
  std::int64_t particles = 0;
  std::string scene_toml;  // the resolved scene text
  // RNG state: the RNG is counter-based on (seed, particle id), so the seed is the whole state
  std::uint64_t seed = 0;
  std::int64_t rebuilds = 0;  // neighbour rebuild count so far (diagnostic)
  // Written as this build's kCheckpointFormatVersion, whatever is passed; on read, the file's (a version
  // newer than the build's is refused).
  int format_version = kCheckpointFormatVersion;
};

// Knobs of write_checkpoint for tests and measurements; a run uses the defaults.
struct CheckpointWriteOptions {
  // Rows of each id block sent per round when the particles are redistributed; 0: the size rule of
  // checkpoint.cpp (bounded extra memory). Nonzero also forces the rounds where the ranks hold their blocks.
  std::size_t chunk_rows = 0;
  long long* rounds = nullptr;  // if set, receives the number of rounds taken (0: each rank wrote its own)
  // Test hooks (the same on every rank): after half of the datasets, throw IOError (fail_half_way) or wait
  // stall_seconds first (so that a test can kill the process inside a write).
  bool fail_half_way = false;
  double stall_seconds = 0;
};

// Collective. Writes <dir>/checkpoint_<step, 10 digits>.h5 atomically: the data go to <final>.tmp in the same
// directory (created if missing), which is flushed, closed and fsync'ed before rank 0 renames it over the
// final name and fsyncs the directory; then of the checkpoints in dir with a step up to meta.step all but the
// newest `keep` are removed (keep <= 0 keeps all; later ones are never touched). Returns the final path. p's owned particles [0, nlocal) are written; p itself is not
// modified. Over all ranks the ids must be exactly 0..N-1 with N == meta.particles, and meta.dim == p.dim
// (else InputError). On failure (IOError, InputError, on every rank) the temporary is removed and no file of
// the final name is created or touched, so the previous checkpoint stays intact (opt's
// fail_half_way and stall_seconds exercise that).
std::string write_checkpoint(MPI_Comm comm, const std::string& dir, const Particles& p,
                             const CheckpointMeta& meta, int keep, const CheckpointWriteOptions& opt = {});

// Collective. Reads a checkpoint; on return p holds this rank's contiguous block of ids [N*r/P, N*(r+1)/P) in
// id order (nlocal set, nghost 0, p.dim = meta.dim) with id, x, v and a filled for k < dim, and returns the
// meta. Any problem throws InputError with the same one-line message on every rank, "checkpoint <path>:
// <problem>", e.g. "no such file", "not an HDF5 file", "truncated (...)", "not a granular checkpoint (no
// /particles/id)", "checksum mismatch (...)", "format version 3 is newer than this build's 1". p's buffers
// are reused when large enough; after an error its content is unspecified.
CheckpointMeta read_checkpoint(MPI_Comm comm, const std::string& path, Particles& p);

// The newest checkpoint_<step>.h5 in dir by the step in its name ("" if none or no such dir); temporaries and
// other files are ignored. Not collective (call it on every rank, or on one and broadcast).
std::string newest_checkpoint(const std::string& dir);
// Every checkpoint_<step>.h5 in dir as (step, path), oldest first (same rules as newest_checkpoint).
std::vector<std::pair<std::int64_t, std::string>> list_checkpoints(const std::string& dir);

// The file name a checkpoint of this step gets: "checkpoint_0000000042.h5".
std::string checkpoint_name(std::int64_t step);

// Collective. Snapshot for viewing: ids, positions and velocities of the owned particles inside the
// axis-aligned box [lo, hi) (lo == nullptr or hi == nullptr: all), written to path (HDF5: /id (M), /position
// (M x d), /velocity (M x d), root attribute time), in rank order, plus path + ".xdmf", which ParaView opens
// as a point cloud.
void write_snapshot(MPI_Comm comm, const std::string& path, const Particles& p, const double* lo,
                    const double* hi, double t);

}  // namespace granular
