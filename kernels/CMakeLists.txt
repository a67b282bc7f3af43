# Pure per-rank compute: OpenMP only, no MPI or HDF5 (the link line enforces it), so every kernel is testable alone.
add_library(granular_kernels STATIC
  cell_grid.cpp
  cell_sort.cpp
  neighbor_build.cpp
  activity.cpp
  restitution.cpp
  fit.cpp
  density.cpp
  boxcount.cpp
)
target_include_directories(granular_kernels PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(granular_kernels PUBLIC granular_flags OpenMP::OpenMP_CXX)
