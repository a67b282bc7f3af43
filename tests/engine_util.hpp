// Helpers for tests that run the engine in-process on a communicator.
#pragma once
#include <mpi.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "app/simulation.hpp"
#include "io/report.hpp"

namespace granular::testing {

// A fresh temporary folder with the same name on every rank of comm.
inline std::string temp_dir(MPI_Comm comm, const std::string& tag) {
  int rank = 0;
  MPI_Comm_rank(comm, &rank);
  char buf[512] = {0};
  if (rank == 0) {
    std::string d = (std::filesystem::temp_directory_path() / ("granular_test_" + tag + "_" + std::to_string(getpid()) +
                                                                "_" + std::to_string(std::rand())))
                        .string();
    std::filesystem::remove_all(d);
    std::filesystem::create_directories(d);
    d.copy(buf, sizeof(buf) - 1);
  }
  MPI_Bcast(buf, sizeof(buf), MPI_CHAR, 0, comm);
  return buf;
}

struct RunOut {
  int rc = -1;
  std::string hash;
  Particles state;
  std::string dir;
};

// Runs the scene of `sets` in a fresh folder (or, with `restart`, continues in the folder `tag`) with the test
// hooks `hooks`.
inline RunOut run_scene(MPI_Comm comm, const std::vector<std::string>& sets, const std::string& tag,
                        const std::string& restart = "", const TestHooks& hooks = {}) {
  RunOut r;
  r.dir = restart.empty() ? temp_dir(comm, tag) : tag;
  RunOptions o;
  o.sets = sets;
  o.out_dir = r.dir;
  o.quiet = true;
  o.restart = restart;
  o.hooks = hooks;
  o.final_state = &r.state;
  o.final_hash = &r.hash;
  r.rc = run_simulation(comm, o);
  return r;
}

// A file's bytes (empty if it cannot be read).
inline std::vector<char> file_bytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::vector<char>(std::istreambuf_iterator<char>(f), {});
}

inline nlohmann::json read_report(const std::string& dir) {
  std::ifstream in(dir + "/report.json");
  return nlohmann::json::parse(in);
}

inline std::vector<double> series_column(const std::string& dir, const std::string& name) {
  std::vector<std::string> cols;
  std::vector<std::vector<double>> rows;
  std::vector<double> out;
  if (!read_series(dir + "/series.csv", cols, rows)) return out;
  for (std::size_t c = 0; c < cols.size(); ++c)
    if (cols[c] == name)
      for (const auto& row : rows) out.push_back(row[c]);
  return out;
}

}  // namespace granular::testing
