#include "io/outdir.hpp"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <memory>
#include <system_error>

#include "comm/collective.hpp"
#include "io/checkpoint.hpp"
#include "kernels/errors.hpp"

namespace granular {

namespace fs = std::filesystem;

namespace {

// The files a run writes at the folder's top; with DIR/checkpoints/checkpoint_*.h5 they are its results.
constexpr const char* kResultFiles[] = {"report.json", "series.csv",  "fields.h5",
                                        "fields.xdmf", "snapshot.h5", "snapshot.h5.xdmf"};

std::string canonical_or_self(const fs::path& p) {
  std::error_code ec;
  const fs::path c = fs::weakly_canonical(p, ec);
  return ec ? p.lexically_normal().string() : c.string();
}

std::string holder_of(int fd) {
  char buf[256] = {0};
  const ssize_t n = ::pread(fd, buf, sizeof buf - 1, 0);
  std::string s = n > 0 ? std::string(buf, static_cast<std::size_t>(n)) : std::string();
  while (!s.empty() && (s.back() == '\n' || s.back() == ' ')) s.pop_back();
  return s.empty() ? "a run that has not written its name yet" : s;
}

void remove_file(const fs::path& p) {
  std::error_code ec;
  fs::remove(p, ec);
  if (ec) throw IOError(p.string() + ": cannot remove it (--overwrite): " + ec.message());
}

int lock_folder(const FolderClaim& c) {
  const fs::path dir(c.dir);
  std::error_code ec;
  fs::create_directories(dir / "checkpoints", ec);
  if (ec) throw IOError(c.dir + ": cannot create the output folder: " + ec.message());
  const std::string lock_path = (dir / ".lock").string();
  const int fd = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0) throw IOError(lock_path + ": cannot open the folder's lock: " + std::strerror(errno));
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    if (err == EWOULDBLOCK) {
      const std::string who = holder_of(fd);
      ::close(fd);
      throw InputError("--out " + c.dir + ": the folder is in use by another run (" + who + ", holding " +
                       lock_path + "); wait for it to end or choose another --out");
    }
    std::fprintf(stderr,
                 "warning: %s: no lock on the output folder (%s); make sure no other run writes there\n",
                 lock_path.c_str(), std::strerror(err));
  }
  char host[256] = {0};
  ::gethostname(host, sizeof host - 1);
  const std::string me = "host " + std::string(host) + " pid " + std::to_string(::getpid()) + "\n";
  if (::ftruncate(fd, 0) != 0 || ::pwrite(fd, me.data(), me.size(), 0) != static_cast<ssize_t>(me.size())) {
    ::close(fd);
    throw IOError(lock_path + ": cannot write the holder's name: " + std::strerror(errno));
  }
  return fd;
}

void apply_rule(const FolderClaim& c) {
  const fs::path dir(c.dir);
  const std::string from = c.restart_from.empty() ? std::string() : canonical_or_self(c.restart_from);
  const std::string parent = from.empty() ? std::string() : fs::path(from).parent_path().string();
  const bool same_run =
      !from.empty() && (parent == canonical_or_self(dir / "checkpoints") || parent == canonical_or_self(dir));
  const auto ckpts = list_checkpoints((dir / "checkpoints").string());
  if (same_run) {
    std::vector<std::string> later;
    for (const auto& [step, path] : ckpts) {
      bool skip = false;
      for (const auto& bad : c.ignore) skip = skip || canonical_or_self(bad) == canonical_or_self(path);
      if (step > c.restart_step && !skip) later.push_back(path);
    }
    if (later.empty()) return;
    if (!c.overwrite)
      throw InputError("--out " + c.dir + ": the folder holds " + std::to_string(later.size()) +
                       " checkpoint(s) past the restart's step " + std::to_string(c.restart_step) +
                       " (newest: " + later.back() + "); continue from the newest with --restart " + c.dir +
                       ", or pass --overwrite to remove the later ones");
    for (const auto& p : later) remove_file(p);
    return;
  }
  std::string found;
  for (const char* f : kResultFiles) {
    std::error_code ec;
    if (fs::exists(dir / f, ec)) found += (found.empty() ? "" : ", ") + std::string(f);
  }
  if (!ckpts.empty()) found += (found.empty() ? "" : ", ") + std::to_string(ckpts.size()) + " checkpoint(s)";
  if (found.empty()) return;
  if (!c.overwrite)
    throw InputError("--out " + c.dir + ": the folder holds another run's results (" + found +
                     "); continue that run with --restart " + c.dir +
                     ", pass --overwrite to replace them, or choose another --out");
  for (const char* f : kResultFiles) remove_file(dir / f);
  for (const auto& [step, path] : ckpts)
    if (from.empty() || canonical_or_self(path) != from) remove_file(path);
}

}  // namespace

OutputLock& OutputLock::operator=(OutputLock&& o) noexcept {
  if (this != &o) {
    if (fd_ >= 0) ::close(fd_);
    fd_ = o.fd_;
    o.fd_ = -1;
  }
  return *this;
}

OutputLock::~OutputLock() {
  if (fd_ >= 0) ::close(fd_);  // closing the last descriptor releases the flock
}

OutputLock claim_output_folder(MPI_Comm comm, const FolderClaim& claim) {
  int rank = 0;
  MPI_Comm_rank(comm, &rank);
  OutputLock lock;
  std::unique_ptr<Error> err;
  if (rank == 0) {
    try {
      lock = OutputLock(lock_folder(claim));
      apply_rule(claim);
    } catch (const Error& e) {
      err = std::make_unique<Error>(e);
    } catch (const std::exception& e) {
      err = std::make_unique<IOError>(claim.dir + ": " + e.what());
    }
  }
  comm::agree(comm, err.get());
  return lock;
}

}  // namespace granular
