target_sources(granular_core PRIVATE
  scene.cpp
  admission.cpp
  simulation.cpp
  converge.cpp
)

add_executable(granular main.cpp)
target_link_libraries(granular PRIVATE granular_core CLI11::CLI11)
if(GRANULAR_PYTHON)
  # `granular converge` draws its plot with this interpreter and script when they are there
  set_source_files_properties(converge.cpp TARGET_DIRECTORY granular_core PROPERTIES COMPILE_DEFINITIONS
    "GRANULAR_PYTHON_EXE=\"${GRANULAR_PYTHON}\";GRANULAR_PLOT_CONVERGE=\"${CMAKE_SOURCE_DIR}/scripts/plot_converge.py\"")
endif()
