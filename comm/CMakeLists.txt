# Everything that calls MPI.
target_sources(granular_core PRIVATE
  collective.cpp
  exchange.cpp
  slab.cpp
)
