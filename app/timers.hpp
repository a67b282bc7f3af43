// Phase timers of the step loop (LAMMPS's Verlet::run breakdown), reduced over ranks at the end.
#pragma once
#include <mpi.h>

#include <array>
#include <string>

namespace granular {

enum Phase : int { kForce, kNeighbor, kComm, kIntegrate, kAnalysis, kIO, kOther, kPhases };
inline const char* phase_name(int p) {
  static const char* n[] = {"force", "neighbor", "comm", "integrate", "analysis", "io", "other"};
  return n[p];
}

struct Timers {
  std::array<double, kPhases> t{};
  double comm_hidden = 0;  // time the ghost refresh was in flight while interior forces were computed
  double start = 0;
  void add(int p, double dt) { t[p] += dt; }
  double total() const {
    double s = 0;
    for (double x : t) s += x;
    return s;
  }
};

// Scoped timer: adds the elapsed wall time to one phase.
struct Scoped {
  Timers& T;
  int p;
  double t0;
  Scoped(Timers& tm, int ph) : T(tm), p(ph), t0(MPI_Wtime()) {}
  ~Scoped() { T.add(p, MPI_Wtime() - t0); }
};

}  // namespace granular
