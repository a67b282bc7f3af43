find_package(GTest 1.10 REQUIRED)

# One MPI-aware main for every GoogleTest binary: MPI_Init_thread, only rank 0 prints, all ranks agree.
add_library(granular_test_main STATIC mpi_main.cpp)
target_link_libraries(granular_test_main PUBLIC granular_core GTest::gtest)

function(granular_gtest name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE granular_test_main)
endfunction()

# Runs a test binary (or any command) under mpiexec with RANKS ranks and THREADS OpenMP threads each.
function(granular_mpi_test target ranks threads)
  add_test(NAME ${target}.np${ranks}.t${threads}
           COMMAND ${MPIEXEC_EXECUTABLE} --oversubscribe ${MPIEXEC_NUMPROC_FLAG} ${ranks} $<TARGET_FILE:${target}>)
  set_tests_properties(${target}.np${ranks}.t${threads} PROPERTIES
    ENVIRONMENT "${GRANULAR_MPI_ENV};OMP_NUM_THREADS=${threads}" PROCESSORS ${ranks} TIMEOUT 600)
endfunction()

granular_gtest(test_collective test_collective.cpp)
foreach(np 1 2 3 4)
  granular_mpi_test(test_collective ${np} 1)
endforeach()
