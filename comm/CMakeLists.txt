# Everything that calls MPI.
target_sources(granular_core PRIVATE
  collective.cpp
  placement.cpp
  exchange.cpp
  slab.cpp
)
