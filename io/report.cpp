#include "io/report.hpp"

#include <sys/stat.h>

#include <cmath>
#include <filesystem>
#include <system_error>
#include <cstdio>
#include <fstream>
#include <sstream>

#include "kernels/errors.hpp"

namespace granular {

SeriesWriter::~SeriesWriter() {
  if (f_) std::fclose(f_);
}

void SeriesWriter::open(const std::string& path, const std::vector<std::string>& columns,
                        const std::vector<std::vector<double>>& keep_rows) {
  path_ = path;
  if (f_) std::fclose(f_);
  f_ = std::fopen(path.c_str(), "w");
  if (!f_) throw IOError(path + ": cannot open for writing");
  text_.clear();
  for (std::size_t i = 0; i < columns.size(); ++i) text_ += (i ? "," : "") + columns[i];
  text_ += "\n";
  if (std::fputs(text_.c_str(), f_) < 0 || std::fflush(f_) != 0) throw IOError(path_ + ": write failed (disk full?)");
  for (const auto& r : keep_rows) row(r);
}

void SeriesWriter::reopen_if_gone() {
  struct stat open_st {}, path_st {};
  if (::fstat(::fileno(f_), &open_st) == 0 && ::stat(path_.c_str(), &path_st) == 0 && open_st.st_ino == path_st.st_ino &&
      open_st.st_dev == path_st.st_dev)
    return;
  std::fclose(f_);
  std::error_code ec;
  const auto parent = std::filesystem::path(path_).parent_path();
  if (!parent.empty()) std::filesystem::create_directories(parent, ec);
  f_ = std::fopen(path_.c_str(), "w");
  if (!f_) throw IOError(path_ + ": the file went during the run and cannot be written again");
  std::fprintf(stderr, "warning: %s went during the run; written again from memory\n", path_.c_str());
  if (std::fputs(text_.c_str(), f_) < 0) throw IOError(path_ + ": write failed (disk full?)");
}

void SeriesWriter::row(const std::vector<double>& values) {
  reopen_if_gone();
  std::string line;
  char buf[40];
  for (std::size_t i = 0; i < values.size(); ++i) {
    if (i) line += ',';
    if (std::isfinite(values[i])) {
      std::snprintf(buf, sizeof buf, "%.17g", values[i]);
      line += buf;
    }
  }
  line += '\n';
  text_ += line;
  if (std::fputs(line.c_str(), f_) < 0 || std::fflush(f_) != 0) throw IOError(path_ + ": write failed (disk full?)");
}

bool read_series(const std::string& path, std::vector<std::string>& columns, std::vector<std::vector<double>>& rows) {
  std::ifstream in(path);
  if (!in) return false;
  std::string line;
  if (!std::getline(in, line)) return false;
  columns.clear();
  {
    std::stringstream ss(line);
    std::string c;
    while (std::getline(ss, c, ',')) columns.push_back(c);
  }
  rows.clear();
  while (std::getline(in, line)) {
    std::vector<double> r;
    std::size_t start = 0;
    while (true) {
      const auto comma = line.find(',', start);
      const std::string cell = line.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
      r.push_back(cell.empty() ? NAN : std::strtod(cell.c_str(), nullptr));
      if (comma == std::string::npos) break;
      start = comma + 1;
    }
    if (r.size() == columns.size()) rows.push_back(r);
  }
  return true;
}

void write_json_atomic(const std::string& path, const nlohmann::json& j) {
  const std::string tmp = path + ".tmp";
  std::error_code ec;
  const auto parent = std::filesystem::path(path).parent_path();
  if (!parent.empty()) std::filesystem::create_directories(parent, ec);
  {
    std::ofstream out(tmp);
    if (!out) throw IOError(tmp + ": cannot open for writing");
    out << j.dump(2) << "\n";
    out.flush();
    if (!out) throw IOError(tmp + ": write failed (disk full?)");
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) throw IOError(path + ": cannot rename the report into place");
}

}  // namespace granular
