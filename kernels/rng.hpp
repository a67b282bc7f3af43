// Counter-based randomness: every draw is a pure function of (scene seed, global particle id, stream, counter),
// so the initial state does not depend on ranks, threads or the order particles are visited.
#pragma once
#include <cmath>
#include <cstdint>

namespace granular {

inline std::uint64_t splitmix64(std::uint64_t z) {
  z += 0x9e3779b97f4a7c15ULL;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

struct CounterRng {
  std::uint64_t key;
  CounterRng(std::uint64_t seed, std::uint64_t id, std::uint64_t stream)
      : key(splitmix64(splitmix64(seed ^ 0x6a09e667f3bcc908ULL) ^ splitmix64(id + 0x3c6ef372fe94f82bULL) ^
                       (stream * 0xa54ff53a5f1d36f1ULL))) {}
  std::uint64_t bits(std::uint64_t counter) const { return splitmix64(key ^ splitmix64(counter)); }
  // uniform in [0, 1)
  double uniform(std::uint64_t counter) const { return static_cast<double>(bits(counter) >> 11) * 0x1.0p-53; }
  // standard normal from draws 2c and 2c+1 (Box-Muller; 1 - u keeps the log argument in (0, 1])
  double normal(std::uint64_t c) const {
    const double u1 = 1.0 - uniform(2 * c), u2 = uniform(2 * c + 1);
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
  }
};

}  // namespace granular
