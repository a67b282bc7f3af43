# The tests of checkpoint/restart in parallel HDF5 (io/checkpoint.cpp is in granular_io) and their driver.

if(GRANULAR_BUILD_TESTS)
  # tests/CMakeLists.txt sets this in its own directory scope; the functions it defines read it from the caller's.
  if(NOT DEFINED GRANULAR_MPI_ENV)
    set(GRANULAR_MPI_ENV "OMPI_ALLOW_RUN_AS_ROOT=1;OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1;OMPI_MCA_rmaps_base_oversubscribe=1;OMPI_MCA_btl_vader_single_copy_mechanism=none")
  endif()

  granular_gtest(test_checkpoint tests/test_checkpoint.cpp)
  foreach(np 1 2 3)
    granular_mpi_test(test_checkpoint ${np} 1)
  endforeach()
  granular_mpi_test(test_checkpoint 2 2)

  # A small driver: writes a deterministic checkpoint (for the h5py layout test and the LAMMPS converter) and
  # times write/read throughput (scripts/bench_checkpoint.sh).
  add_executable(write_test_checkpoint tests/write_test_checkpoint.cpp)
  target_link_libraries(write_test_checkpoint PRIVATE granular_core)

  if(GRANULAR_PYTHON)
    add_test(NAME test_checkpoint_layout
             COMMAND ${GRANULAR_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/tests/test_checkpoint_layout.py
                     --writer $<TARGET_FILE:write_test_checkpoint> --mpiexec ${MPIEXEC_EXECUTABLE}
                     --converter ${CMAKE_CURRENT_SOURCE_DIR}/scripts/to_lammps_data.py
                     --workdir ${CMAKE_CURRENT_BINARY_DIR}/test_checkpoint_layout)
    set_tests_properties(test_checkpoint_layout PROPERTIES ENVIRONMENT "${GRANULAR_MPI_ENV}" PROCESSORS 2 TIMEOUT 300)
  endif()
endif()
