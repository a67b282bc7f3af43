# Scenes, the run, the analysis driver, converge; and the executable.
add_library(granular_app STATIC
  scene.cpp
  admission.cpp
  simulation.cpp
  engine.cpp
  initial.cpp
  step_graph.cpp
  active_set.cpp
  rebuild.cpp
  balance.cpp
  diagnostics.cpp
  report.cpp
  converge.cpp
  analysis.cpp
)
target_link_libraries(granular_app PUBLIC granular_io tomlplusplus::tomlplusplus fmt::fmt nlohmann_json::nlohmann_json)

add_executable(granular main.cpp)
target_link_libraries(granular PRIVATE granular_core CLI11::CLI11)
if(GRANULAR_PYTHON)
  # `granular converge` draws its plot with this interpreter and script when they are there
  set_source_files_properties(converge.cpp PROPERTIES COMPILE_DEFINITIONS
    "GRANULAR_PYTHON_EXE=\"${GRANULAR_PYTHON}\";GRANULAR_PLOT_CONVERGE=\"${CMAKE_SOURCE_DIR}/scripts/plot_converge.py\"")
endif()
