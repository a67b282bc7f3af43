// The data of one rank: a structure of arrays, owned particles first ([0, nlocal)), ghosts after
// ([nlocal, nlocal + nghost)). Components beyond `dim` are allocated but unused (kept empty), so 2D and 3D share the
// layout and the kernels, templated on the dimension, touch only what they need.
#pragma once
#include <array>
#include <cstddef>
#include <cstdint>
#include <vector>

namespace granular {

struct Particles {
  int dim = 3;
  std::size_t nlocal = 0;  // owned
  std::size_t nghost = 0;  // copies of neighbours' boundary particles, refreshed every step
  std::vector<std::uint64_t> id;
  std::array<std::vector<double>, 3> x;  // positions, always wrapped into [0, L)
  std::array<std::vector<double>, 3> v;  // velocities (half-step inside a step, full step at its end)
  std::array<std::vector<double>, 3> a;  // accelerations of the owned particles (force / m)

  std::size_t total() const { return nlocal + nghost; }
  // Grows the arrays to hold n particles and 8 more (the neighbour build's masked vector loads may touch up to 7
  // slots past the last particle); never shrinks, so buffers are reused across rebuilds.
  void reserve_total(std::size_t n) {
    if (id.size() < n + 8) {
      std::size_t cap = n + n / 32 + 16;  // little headroom: the arrays are most of the memory per particle
      id.resize(cap);
      for (int k = 0; k < dim; ++k) {
        x[k].resize(cap);
        v[k].resize(cap);
        a[k].resize(cap);
      }
    }
  }
};

}  // namespace granular
