# The paper's measurements (issue 3): density grid, PDF, FFTW-MPI spectrum, cluster size, box-counting dimension,
# power-law fits, the fields.h5 writer. Included from the top-level CMakeLists.txt after tests/.
target_sources(granular_core PRIVATE
  kernels/density.cpp
  kernels/boxcount.cpp
  comm/fft_grid.cpp
  io/fields.cpp
  app/analysis.cpp
)

if(GRANULAR_BUILD_TESTS)
  # pure kernels: one rank is enough
  granular_gtest(test_analysis_kernels tests/test_analysis_kernels.cpp)
  granular_mpi_test(test_analysis_kernels 1 1)
  # distributed: every result must be the same on 1, 2 and 3 ranks (3 does not divide the grids used)
  granular_gtest(test_spectrum tests/test_spectrum.cpp)
  granular_gtest(test_analysis tests/test_analysis.cpp)
  foreach(np 1 2 3)
    granular_mpi_test(test_spectrum ${np} 1)
    granular_mpi_test(test_analysis ${np} 1)
  endforeach()
  # the analysis is not threaded; one 2-thread run guards against that changing silently
  granular_mpi_test(test_analysis 2 2)
endif()
