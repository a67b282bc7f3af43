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
  // slots past the last particle); never shrinks, so buffers are reused across rebuilds. Each array is reserved to
  // exactly the new size first: resize alone would let the vector double its capacity (the arrays are most of the
  // memory per particle, so 1/32 headroom, and a growth by a few ghosts must not double them).
  // extra: room asked for beyond n and the headroom (the ghosts a slab will hold, at the start).
  void reserve_total(std::size_t n, std::size_t extra = 0) {
    if (id.size() < n + 8) {
      const std::size_t cap = n + extra + n / 32 + 16;
      auto grow = [cap](auto& arr) {
        arr.reserve(cap);
        arr.resize(cap);
      };
      grow(id);
      for (int k = 0; k < dim; ++k) {
        grow(x[k]);
        grow(v[k]);
        grow(a[k]);
      }
    }
  }
};

}  // namespace granular
