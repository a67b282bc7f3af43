# Engine tests: analytic kernel checks, MPI invariants on 1-4 ranks x 1-2 threads, Haff's law, bad inputs.
if(GRANULAR_BUILD_TESTS)
  granular_gtest(test_contact tests/test_contact.cpp)
  granular_mpi_test(test_contact 1 1)

  granular_gtest(test_engine tests/test_engine.cpp)
  foreach(cfg "1;1" "2;1" "3;2" "4;1" "1;2")
    list(GET cfg 0 np)
    list(GET cfg 1 nt)
    granular_mpi_test(test_engine ${np} ${nt})
  endforeach()
endif()

if(GRANULAR_BUILD_TESTS)
  granular_gtest(test_haff tests/test_haff.cpp)
  granular_mpi_test(test_haff 2 1)
endif()

if(GRANULAR_BUILD_TESTS)
  add_test(NAME bad_inputs COMMAND ${CMAKE_SOURCE_DIR}/tests/bad_inputs.sh $<TARGET_FILE:granular>)
  set_tests_properties(bad_inputs PROPERTIES TIMEOUT 600)
  add_test(NAME signal_restart COMMAND ${CMAKE_SOURCE_DIR}/tests/signal_restart.sh $<TARGET_FILE:granular>)
  set_tests_properties(signal_restart PROPERTIES TIMEOUT 600)
endif()

if(GRANULAR_BUILD_TESTS)
  granular_gtest(test_converge tests/test_converge.cpp)
  granular_mpi_test(test_converge 1 1)
endif()
