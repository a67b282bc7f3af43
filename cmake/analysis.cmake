# The paper's measurements (issue 3): density grid, PDF, FFTW-MPI spectrum, cluster size, box-counting dimension,
# power-law fits, the fields.h5 writer. Included from the top-level CMakeLists.txt after tests/.
target_sources(granular_core PRIVATE
  kernels/density.cpp
  kernels/boxcount.cpp
)

if(GRANULAR_BUILD_TESTS)
  # pure kernels: one rank is enough
  granular_gtest(test_analysis_kernels tests/test_analysis_kernels.cpp)
  granular_mpi_test(test_analysis_kernels 1 1)
endif()
