// The state hash of report.json: a 128-bit digest of every particle's id, position and velocity bits.
// Each particle is mixed on its own and the per-particle words are added mod 2^64 (two independent lanes), which
// is the same as hashing in id order for the purpose of "equal hash <=> equal state" but needs no gather and is
// exact over ranks (integer sums are associative).
#pragma once
#include <cstdint>
#include <cstring>

#include "kernels/rng.hpp"

namespace granular {

inline std::uint64_t dbits(double x) {
  std::uint64_t b;
  std::memcpy(&b, &x, sizeof b);
  return b;
}

struct HashLanes {
  std::uint64_t a = 0, b = 0;
  void add(std::uint64_t id, const double* xs, int nx) {
    std::uint64_t ha = splitmix64(id ^ 0x243f6a8885a308d3ULL), hb = splitmix64(id ^ 0x13198a2e03707344ULL);
    for (int k = 0; k < nx; ++k) {
      ha = splitmix64(ha ^ dbits(xs[k]));
      hb = splitmix64(hb + dbits(xs[k]) * 0x9e3779b97f4a7c15ULL);
    }
    a += ha;
    b += hb;
  }
};

}  // namespace granular
