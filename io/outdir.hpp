// A run owns its output folder. Rank 0 holds an flock on DIR/.lock (the holder's host and pid written in it)
// for the run's lifetime, so a second run into the folder is refused instead of both overwriting each other's
// files. A folder that holds results (report.json, series.csv, fields.h5, snapshot.h5, checkpoints) belongs
// to the run that wrote them: a fresh run there is refused unless asked to overwrite; a restart may continue
// into the folder of the checkpoint it starts from. flock is advisory and per host on some network file
// systems; where it is not supported the run goes on with a warning.
#pragma once
#include <mpi.h>

#include <cstdint>
#include <string>
#include <vector>

namespace granular {

struct FolderClaim {
  std::string dir;
  bool overwrite = false;  // --overwrite: clear the old run's results first (see claim_output_folder)
  // a restart: the checkpoint it continues from and its step; empty for a fresh run
  std::string restart_from;
  std::int64_t restart_step = -1;
  std::vector<std::string> ignore;  // checkpoints that failed their checks (skipped by the restart)
};

// Releases the lock when destroyed (or when the process ends, whatever ends it).
class OutputLock {
 public:
  OutputLock() = default;
  explicit OutputLock(int fd) : fd_(fd) {}
  OutputLock(OutputLock&& o) noexcept : fd_(o.fd_) { o.fd_ = -1; }
  OutputLock& operator=(OutputLock&& o) noexcept;
  OutputLock(const OutputLock&) = delete;
  OutputLock& operator=(const OutputLock&) = delete;
  ~OutputLock();

 private:
  int fd_ = -1;
};

// Collective. Creates DIR (and DIR/checkpoints), takes the lock, then applies the ownership rule:
//  - another live run holds the lock: InputError naming the holder;
//  - a fresh run, or a restart from a checkpoint outside DIR, into a folder with results: InputError, unless
//    overwrite, which removes those results first (never the checkpoint being restarted from);
//  - a restart from DIR's own checkpoints (the chain's case) continues there; if the folder holds checkpoints
//    past the restart's step (a later state this run would mix with its own), InputError unless overwrite,
//    which removes those later checkpoints.
// Errors are raised on every rank (comm::agree); an unusable folder is an IOError.
OutputLock claim_output_folder(MPI_Comm comm, const FolderClaim& claim);

}  // namespace granular
