#include "io/report.hpp"

#include <cmath>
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
  f_ = std::fopen(path.c_str(), "w");
  if (!f_) throw IOError(path + ": cannot open for writing");
  for (std::size_t i = 0; i < columns.size(); ++i) std::fprintf(f_, "%s%s", i ? "," : "", columns[i].c_str());
  std::fprintf(f_, "\n");
  for (const auto& r : keep_rows) row(r);
}

void SeriesWriter::row(const std::vector<double>& values) {
  for (std::size_t i = 0; i < values.size(); ++i) {
    if (std::isfinite(values[i])) std::fprintf(f_, "%s%.17g", i ? "," : "", values[i]);
    else std::fprintf(f_, "%s", i ? "," : "");
  }
  std::fprintf(f_, "\n");
  if (std::fflush(f_) != 0) throw IOError(path_ + ": write failed (disk full?)");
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
