#include "kernels/team.hpp"

#include <utility>

namespace granular {

namespace {
std::vector<double>& shares() {
  static std::vector<double> s;
  return s;
}
}  // namespace

void set_team_shares(std::vector<double> cum) { shares() = std::move(cum); }
const std::vector<double>& team_shares() { return shares(); }

}  // namespace granular
