# Engine tests: analytic kernel checks, scenes, MPI invariants on 1-4 ranks x 1-3 threads, Haff's law, the
# error ladder, and the shell-driven suites that run the granular binary (bad inputs, extreme scenes, signals and
# restarts, a long elastic run).
if(GRANULAR_BUILD_TESTS)
  foreach(t test_contact test_scene test_converge)
    granular_gtest(${t} tests/${t}.cpp)
    granular_mpi_test(${t} 1 1)
  endforeach()

  granular_gtest(test_engine tests/test_engine.cpp)
  foreach(cfg "1;1" "1;2" "1;3" "2;1" "2;2" "3;2" "4;1")
    list(GET cfg 0 np)
    list(GET cfg 1 nt)
    granular_mpi_test(test_engine ${np} ${nt})
  endforeach()

  granular_gtest(test_haff tests/test_haff.cpp)
  granular_mpi_test(test_haff 2 1)

  # series.csv's energies and contact counts against the checkpoints of the same steps, recomputed in numpy
  if(GRANULAR_PYTHON)
    if(NOT DEFINED GRANULAR_MPI_ENV)
      set(GRANULAR_MPI_ENV "OMPI_ALLOW_RUN_AS_ROOT=1;OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1;OMPI_MCA_rmaps_base_oversubscribe=1;OMPI_MCA_btl_vader_single_copy_mechanism=none")
    endif()
    add_test(NAME test_energy_samples
             COMMAND ${GRANULAR_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/tests/test_energy_samples.py
                     --granular $<TARGET_FILE:granular> --mpiexec ${MPIEXEC_EXECUTABLE}
                     --workdir ${CMAKE_CURRENT_BINARY_DIR}/test_energy_samples)
    set_tests_properties(test_energy_samples PROPERTIES ENVIRONMENT "${GRANULAR_MPI_ENV}" PROCESSORS 2 TIMEOUT 300)
    # initial.from: the same bits from a checkpoint and from its LAMMPS data file; bad state files exit 2
    add_test(NAME initial_from COMMAND ${CMAKE_SOURCE_DIR}/tests/initial_from.sh $<TARGET_FILE:granular> ${GRANULAR_PYTHON})
    set_tests_properties(initial_from PROPERTIES PROCESSORS 2 TIMEOUT 600)
  endif()

  # name timeout(s): each runs tests/<name>.sh with the binary
  foreach(cfg "bad_inputs;600" "signal_restart;600" "extreme_scenes;900" "long_elastic;600" "docs_keys;60")
    list(GET cfg 0 name)
    list(GET cfg 1 limit)
    add_test(NAME ${name} COMMAND ${CMAKE_SOURCE_DIR}/tests/${name}.sh $<TARGET_FILE:granular>)
    set_tests_properties(${name} PROPERTIES TIMEOUT ${limit})
  endforeach()

  # two threads confined to one CPU: the run says so in one line, with the fix
  find_program(TASKSET_EXECUTABLE taskset)
  if(TASKSET_EXECUTABLE)
    add_test(NAME placement_warning
             COMMAND ${TASKSET_EXECUTABLE} -c 0 $<TARGET_FILE:granular> run --set system.particles=1000
                     --set run.t_end=0.004 --set analysis.enabled=false --overwrite
                     --out ${CMAKE_CURRENT_BINARY_DIR}/placement_warning)
    set_tests_properties(placement_warning PROPERTIES ENVIRONMENT "OMP_NUM_THREADS=2;${GRANULAR_MPI_ENV}" TIMEOUT 120
                         PASS_REGULAR_EXPRESSION "warning: 2 OpenMP threads per rank, but 1 rank\\(s\\) .* --map-by slot:PE=2 --bind-to core")
  endif()

  # The fault suite (label faults): reused and shared folders, oversized N, crafted checkpoints, signals during
  # startup, kill -9 during a write, a corrupt newest checkpoint, the command line; the full disk apart (a tmpfs
  # mount: skipped without root)
  if(TARGET write_test_checkpoint)
    add_test(NAME fault_suite
             COMMAND ${CMAKE_SOURCE_DIR}/tests/fault_suite.sh $<TARGET_FILE:granular> $<TARGET_FILE:write_test_checkpoint>)
    add_test(NAME fault_suite.disk_full
             COMMAND ${CMAKE_SOURCE_DIR}/tests/fault_suite.sh $<TARGET_FILE:granular> $<TARGET_FILE:write_test_checkpoint>
                     disk_full)
    set_tests_properties(fault_suite fault_suite.disk_full PROPERTIES LABELS faults TIMEOUT 300 PROCESSORS 2)
    set_tests_properties(fault_suite.disk_full PROPERTIES SKIP_RETURN_CODE 77)
  endif()
endif()
