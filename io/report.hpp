// Rank-0 writers of the run's human and machine-readable outputs: series.csv (appended row by row, flushed, so a
// killed run keeps its data) and report.json (written to a temporary, then renamed). The series keeps its text
// in memory (a few kB: one row per analysis time) so that a file removed under the run, or its whole folder, is
// written again in full at the next row instead of the rows going to an unlinked file.
#pragma once
#include <cstdio>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace granular {

class SeriesWriter {
 public:
  SeriesWriter() = default;
  ~SeriesWriter();
  // Opens path; rewrites it with header and the rows kept (e.g. from before a restart).
  void open(const std::string& path, const std::vector<std::string>& columns,
            const std::vector<std::vector<double>>& keep_rows);
  void row(const std::vector<double>& values);
  bool is_open() const { return f_ != nullptr; }

 private:
  void reopen_if_gone();
  std::FILE* f_ = nullptr;
  std::string path_;
  std::string text_;  // header and every row so far
};

// Reads a series.csv written by SeriesWriter: the header and the rows (all columns as doubles, empty -> NaN).
bool read_series(const std::string& path, std::vector<std::string>& columns, std::vector<std::vector<double>>& rows);

// Writes JSON atomically (temporary + rename; the folder is created again if it went). Throws IOError.
void write_json_atomic(const std::string& path, const nlohmann::json& j);

}  // namespace granular
