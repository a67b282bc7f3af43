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
