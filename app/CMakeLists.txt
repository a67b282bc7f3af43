target_sources(granular_core PRIVATE
  scene.cpp
)
