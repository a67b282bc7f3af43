# Everything that calls MPI: slabs, ghosts, migration, exact global sums, error agreement, placement, the FFT grid.
add_library(granular_comm STATIC
  collective.cpp
  runtime.cpp
  placement.cpp
  exchange.cpp
  slab.cpp
  fft_grid.cpp
)
target_link_libraries(granular_comm PUBLIC granular_kernels MPI::MPI_CXX granular_fftw3_mpi PRIVATE fmt::fmt)
