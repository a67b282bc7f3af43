target_sources(granular_core PRIVATE
  report.cpp
  initial_state.cpp
)
