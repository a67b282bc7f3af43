# Files: parallel-HDF5 checkpoints and snapshots, fields.h5, series.csv and report.json, the output folder's lock.
add_library(granular_io STATIC
  report.cpp
  checkpoint.cpp
  fields.cpp
  outdir.cpp
  initial_state.cpp
)
target_link_libraries(granular_io PUBLIC granular_comm HDF5::HDF5 nlohmann_json::nlohmann_json PRIVATE fmt::fmt)
