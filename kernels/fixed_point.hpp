// Fixed-point numbers in 2^-60 units held in 128-bit integers. Integer addition is associative, so a sum of them
// does not depend on the order of its terms or on how they were split over threads and ranks: the exact sums of
// the energies, momenta and density fields are built from them.
#pragma once
#include <cmath>
#include <cstdint>
#include <cstring>

namespace granular::fixed {

__extension__ typedef __int128 int128;
__extension__ typedef unsigned __int128 uint128;

// |x| < 2^40 (2^100 units) leaves room for 2^26 such terms in a sum.
inline constexpr double kLimit = 1099511627776.0;

// trunc(x 2^60), straight from the bits (no double -> int128 conversion call: this runs once per term). A value
// of 2^40 or more in magnitude, or not finite, sets bad and gives 0.
inline int128 from_double(double x, bool& bad) {
  if (!(std::fabs(x) < kLimit)) {
    bad = true;
    return 0;
  }
  // x = m 2^(ex - 1075) with the 53-bit significand m, so x 2^60 = m 2^(ex - 1015)
  std::uint64_t b;
  std::memcpy(&b, &x, sizeof b);
  const int ex = static_cast<int>((b >> 52) & 0x7ff);
  if (ex == 0) return 0;  // zero or subnormal: below 2^-60 in magnitude, truncates to 0
  const std::uint64_t m = (b & ((std::uint64_t{1} << 52) - 1)) | (std::uint64_t{1} << 52);
  const int sh = ex - 1015;  // at most 1023 + 39 - 1015 = 47: m 2^47 < 2^100
  int128 v = 0;
  if (sh >= 0) v = static_cast<int128>(m) << sh;
  else if (sh > -64) v = static_cast<int128>(m >> -sh);
  return (b >> 63) != 0 ? -v : v;
}

// The nearest double (to within the rounding of two halves) of a sum in 2^-60 units.
inline double to_double(int128 total) {
  const bool neg = total < 0;
  const uint128 u = neg ? static_cast<uint128>(-total) : static_cast<uint128>(total);
  const double hi = static_cast<double>(static_cast<std::uint64_t>(u >> 64));
  const double lo = static_cast<double>(static_cast<std::uint64_t>(u));
  const double r = hi * 16.0 + lo * 0x1p-60;  // (exact scalings by powers of two, as ldexp would give)
  return neg ? -r : r;
}

}  // namespace granular::fixed
