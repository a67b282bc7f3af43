# Pure per-rank compute: no MPI here, so every kernel is testable alone.
target_sources(granular_core PRIVATE
  cells.cpp
  team.cpp
  restitution.cpp
  fit.cpp
)
