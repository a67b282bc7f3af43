// Initial states from files (initial.from): the user's particles instead of the start lattice.
//
// Two formats, told apart by their content, not their name:
//   HDF5: /particles/position and /particles/velocity (float, N x d), optionally /particles/id (integer, N: a
//     permutation of 0..N-1; without it the ids are the row order), root attribute `box` (the side L), and an
//     optional root attribute `radius` checked against system.radius. A granular checkpoint has this layout.
//   LAMMPS data file, atom_style sphere: the header's "N atoms" and "xlo xhi" (ylo yhi, zlo zhi) lines, an
//     `Atoms` section "id type diameter density x y z [ix iy iz]" and a `Velocities` section "id vx vy vz
//     ...". LAMMPS ids start at 1 (granular id = LAMMPS id - 1). The box must be cubic (in 2D: x and y; z is
//     ignored); positions are shifted by xlo (ylo, zlo) into [0, L). Every diameter must be 2 system.radius.
// Every problem is an InputError naming the file and what is wrong (the particle and the field for a bad
// value).
#pragma once
#include <mpi.h>

#include <cstdint>
#include <string>

#include "kernels/particles.hpp"

namespace granular {

struct InitialStateHeader {
  std::string format;          // "HDF5" or "LAMMPS data"
  std::int64_t particles = 0;  // N
  double box = 0;              // L
  double radius = 0;           // the file's radius when it states one (HDF5 attribute `radius`), else 0
};

// Reads only what decides the scene: the format, N and L. Not collective (every rank may call it; the same
// file gives the same answer). Throws InputError for a file that is neither format or whose header is broken.
InitialStateHeader probe_initial_state(const std::string& path, int dim);

// Collective. Fills p's owned particles with a block of the file's particles (a = 0, no ghosts): HDF5 rows
// [N r / P, N (r + 1) / P) read by each rank as a hyperslab; for the text format every rank scans the file
// (text has no random access to rows) and keeps the particles of its id block. Where they lie does not
// matter: the engine's first rebuild migrates them to their slabs, as after a restart. Validates every value
// (finite, inside [0, L) after the shift), the ids (a permutation of 0..N-1) and, for LAMMPS, the diameters
// against 2 R. On a problem every rank throws the same InputError.
void read_initial_state(MPI_Comm comm, const std::string& path, int dim, const InitialStateHeader& head,
                        double R, Particles& p);

}  // namespace granular
