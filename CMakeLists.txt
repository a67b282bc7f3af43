cmake_minimum_required(VERSION 3.24)
project(granular VERSION 0.1.0 LANGUAGES C CXX)
add_compile_definitions(GRANULAR_VERSION="${PROJECT_VERSION}")

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(GRANULAR_NATIVE "Optimize Release builds for the build machine (-march=native); OFF gives a portable x86-64 build" ON)
option(GRANULAR_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(GRANULAR_BUILD_TESTS "Build the test suite" ON)
option(GRANULAR_BUILD_BENCH "Build the Google Benchmark kernels" ON)

# --- dependencies (all from Debian) -------------------------------------------------------------
find_package(MPI 3.1 REQUIRED COMPONENTS C CXX)
find_package(OpenMP 4.5 REQUIRED COMPONENTS CXX)
find_package(PkgConfig REQUIRED)
pkg_check_modules(FFTW3 REQUIRED IMPORTED_TARGET fftw3>=3.3)
find_library(FFTW3_MPI_LIBRARY NAMES fftw3_mpi REQUIRED)
find_path(FFTW3_MPI_INCLUDE_DIR fftw3-mpi.h REQUIRED)
set(HDF5_PREFER_PARALLEL TRUE)
find_package(HDF5 1.10 REQUIRED COMPONENTS C)
if(NOT HDF5_IS_PARALLEL)
  message(FATAL_ERROR "HDF5 at ${HDF5_INCLUDE_DIRS} is serial; install libhdf5-openmpi-dev (parallel HDF5 is required for checkpoints)")
endif()
find_package(tomlplusplus 3 REQUIRED)
find_package(CLI11 2 REQUIRED)
find_package(fmt 9 REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
# Python for the h5py tests and the plotting scripts: the first interpreter that imports numpy, h5py and matplotlib
# (the python3 first on PATH may be a private one without Debian's packages).
set(GRANULAR_PYTHON "" CACHE FILEPATH "Python interpreter with numpy, h5py and matplotlib")
if(NOT GRANULAR_PYTHON)
  foreach(cand /usr/bin/python3 python3)
    find_program(_py NAMES ${cand} NO_CACHE)
    if(_py)
      execute_process(COMMAND ${_py} -c "import numpy, h5py, matplotlib" RESULT_VARIABLE _rc OUTPUT_QUIET ERROR_QUIET)
      if(_rc EQUAL 0)
        set(GRANULAR_PYTHON ${_py} CACHE FILEPATH "Python interpreter with numpy, h5py and matplotlib" FORCE)
        break()
      endif()
    endif()
    unset(_py)
  endforeach()
endif()
if(GRANULAR_PYTHON)
  message(STATUS "Python with numpy/h5py/matplotlib: ${GRANULAR_PYTHON}")
else()
  message(WARNING "no Python with numpy, h5py and matplotlib: Python tests and plots are skipped")
endif()

# A parallel-HDF5 check at configure time: H5_HAVE_PARALLEL must be defined by the headers we compile against.
include(CheckSymbolExists)
set(CMAKE_REQUIRED_INCLUDES ${HDF5_INCLUDE_DIRS} ${MPI_C_INCLUDE_DIRS})
check_symbol_exists(H5_HAVE_PARALLEL "hdf5.h" GRANULAR_HDF5_PARALLEL)
unset(CMAKE_REQUIRED_INCLUDES)
if(NOT GRANULAR_HDF5_PARALLEL)
  message(FATAL_ERROR "hdf5.h in ${HDF5_INCLUDE_DIRS} does not define H5_HAVE_PARALLEL")
endif()

# --- flags ----------------------------------------------------------------------------------------
add_library(granular_flags INTERFACE)
target_compile_options(granular_flags INTERFACE -Wall -Wextra -Wpedantic -Wno-unknown-pragmas)
if(GRANULAR_NATIVE)
  target_compile_options(granular_flags INTERFACE $<$<CONFIG:Release,RelWithDebInfo>:-march=native>)
else()
  target_compile_options(granular_flags INTERFACE $<$<CONFIG:Release,RelWithDebInfo>:-march=x86-64-v2>)
endif()
# No -ffast-math: bitwise reproducibility across decompositions needs strict IEEE evaluation order,
# and contraction into FMA must be the same everywhere, so it is switched off explicitly.
# -fno-trapping-math (Clang's default): no code reads the floating-point exception flags, and with GCC's default a
# loop whose comparisons select between values (the wraps, the clamps) is not turned into vector selects. It
# changes no value: every operation is still the IEEE one, in the written order.
target_compile_options(granular_flags INTERFACE -ffp-contract=off -fno-trapping-math)
if(GRANULAR_SANITIZE)
  target_compile_options(granular_flags INTERFACE -fsanitize=address,undefined -fno-omit-frame-pointer)
  target_link_options(granular_flags INTERFACE -fsanitize=address,undefined)
endif()

# FFTW's MPI interface has no pkg-config file: an imported target of its own.
add_library(granular_fftw3_mpi UNKNOWN IMPORTED)
set_target_properties(granular_fftw3_mpi PROPERTIES IMPORTED_LOCATION ${FFTW3_MPI_LIBRARY}
                      INTERFACE_INCLUDE_DIRECTORIES ${FFTW3_MPI_INCLUDE_DIR} INTERFACE_LINK_LIBRARIES PkgConfig::FFTW3)

# --- the layers, each a library of its own folder's sources ---------------------------------------
#   granular_kernels  per-rank compute: OpenMP only (no MPI, no HDF5), so every kernel is testable alone
#   granular_comm     slabs, ghosts, migration, exact sums, the FFT grid: + MPI, FFTW-MPI
#   granular_io       checkpoints, fields, snapshots, series and report: + HDF5
#   granular_app      scenes, the run, the analysis driver, converge
# granular_core is all of them, for the executable, the tests and the benchmarks.
add_subdirectory(kernels)
add_subdirectory(comm)
add_subdirectory(io)
add_subdirectory(app)
add_library(granular_core INTERFACE)
target_link_libraries(granular_core INTERFACE granular_app)

# The environment of every MPI test (and of scripts/mpirun): Open MPI as root, oversubscription of the 2 cores,
# and yielding instead of busy-waiting when ranks x threads exceed the cores -- without it a 3x2 test run is a
# hundred times slower. Set at the top so every test fragment sees it.
set(GRANULAR_MPI_ENV "OMPI_ALLOW_RUN_AS_ROOT=1;OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1;OMPI_MCA_rmaps_base_oversubscribe=1;OMPI_MCA_btl_vader_single_copy_mechanism=none;OMPI_MCA_mpi_yield_when_idle=1;OMP_WAIT_POLICY=PASSIVE")
if(GRANULAR_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
# Feature fragments: each adds its sources to granular_core and its tests.
include(cmake/analysis.cmake OPTIONAL)
include(cmake/checkpoint.cmake OPTIONAL)
include(cmake/engine_tests.cmake OPTIONAL)
include(tests/scripts.cmake OPTIONAL)

if(GRANULAR_BUILD_BENCH)
  add_subdirectory(bench)
endif()
