// The rule a particle state read from a file must keep before the engine takes it: every value finite, every
// position inside [0, L) (the engine keeps positions wrapped). Shared by checkpoints and initial states.
#pragma once
#include <cmath>
#include <string>

#include <fmt/format.h>

namespace granular {

// "" when component k of field (named as the caller's message wants it) is fine, else what is wrong with it, e.g.
// "position[0] = nan is not finite" or "position[2] = 1000000000 is outside the box [0, 40)".
inline std::string value_problem(const std::string& field, int k, double x, double L, bool position) {
  if (!std::isfinite(x)) return fmt::format("{}[{}] = {} is not finite", field, k, x);
  if (position && !(x >= 0.0 && x < L)) return fmt::format("{}[{}] = {} is outside the box [0, {})", field, k, x, L);
  return {};
}

}  // namespace granular
