find_package(benchmark 1.5 REQUIRED)

# Google Benchmark kernels: they link granular_core, the same code the app runs. MPI is initialised in the
# benchmark's own main (the checkpoint and spectrum benchmarks are collective, on MPI_COMM_SELF).
add_executable(granular_bench bench_kernels.cpp bench_tasks.cpp)
target_link_libraries(granular_bench PRIVATE granular_core benchmark::benchmark)

if(GRANULAR_BUILD_TESTS)
  # tests/ sets GRANULAR_MPI_ENV in its own scope; the same value here when it is not visible.
  if(NOT DEFINED GRANULAR_MPI_ENV)
    set(GRANULAR_MPI_ENV "OMPI_ALLOW_RUN_AS_ROOT=1;OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1;OMPI_MCA_rmaps_base_oversubscribe=1;OMPI_MCA_btl_vader_single_copy_mechanism=none")
  endif()
  # Smoke test: every benchmark, a few iterations each on small sizes (--granular_size=small: 4096 particles,
  # small arrays and grids), so the set-up code and the bitwise check of the general contact kernel against the
  # specialized ones run in CI. 1.7.1 takes --benchmark_min_time as plain seconds.
  add_test(NAME bench_smoke
           COMMAND ${MPIEXEC_EXECUTABLE} ${MPIEXEC_NUMPROC_FLAG} 1 $<TARGET_FILE:granular_bench>
                   --benchmark_min_time=0.01 --granular_size=small)
  # (a benchmark that skips with an error, e.g. a specialized kernel whose bits differ from the general one's,
  # fails the test)
  set_tests_properties(bench_smoke PROPERTIES ENVIRONMENT "${GRANULAR_MPI_ENV};OMP_NUM_THREADS=1" PROCESSORS 1
                       TIMEOUT 600 LABELS bench FAIL_REGULAR_EXPRESSION "ERROR OCCURRED")
  # bench/floor's plumbing: one pair on a tiny scene, the STREAM triad on its small arrays (the numbers mean nothing)
  add_test(NAME bench.floor_smoke
           COMMAND ${CMAKE_COMMAND} -E env GRANULAR_BIN=$<TARGET_FILE:granular> GRANULAR_BENCH=$<TARGET_FILE:granular_bench>
                   ${PROJECT_SOURCE_DIR}/bench/floor --n 4096 --pairs 1 --steps 200 --core 0 --small)
  set_tests_properties(bench.floor_smoke PROPERTIES ENVIRONMENT "${GRANULAR_MPI_ENV}" TIMEOUT 120 LABELS bench
                       PASS_REGULAR_EXPRESSION "step / floor: median [0-9.]+ [(]min")
endif()

if(GRANULAR_BUILD_TESTS AND TARGET granular)
  # The benchmark regression against bench/baseline/ci_2core.json (bench/ci_regression.sh: threshold 25%, best of 5
  # repetitions against the baseline's median). Timed, so labelled perf and left out of the default test presets:
  # a CI job on a machine of the baseline's kind runs `ctest --preset perf`.
  add_test(NAME bench.ci_regression COMMAND ${PROJECT_SOURCE_DIR}/bench/ci_regression.sh ${PROJECT_BINARY_DIR})
  set_tests_properties(bench.ci_regression PROPERTIES ENVIRONMENT "${GRANULAR_MPI_ENV}" TIMEOUT 900 PROCESSORS 2
                       LABELS perf)
  # its plumbing, untimed (one repetition, a threshold nothing can cross, any machine): in the default run
  add_test(NAME bench.ci_regression_plumbing
           COMMAND ${PROJECT_SOURCE_DIR}/bench/ci_regression.sh -r 1 -t 1000 -f ${PROJECT_BINARY_DIR})
  set_tests_properties(bench.ci_regression_plumbing PROPERTIES ENVIRONMENT "${GRANULAR_MPI_ENV}" TIMEOUT 300
                       PROCESSORS 2 LABELS bench PASS_REGULAR_EXPRESSION "end_to_end_64000_1000")
endif()
