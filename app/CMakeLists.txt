target_sources(granular_core PRIVATE
  scene.cpp
  simulation.cpp
  converge.cpp
)

add_executable(granular main.cpp)
target_link_libraries(granular PRIVATE granular_core CLI11::CLI11)
