target_sources(granular_core PRIVATE
  report.cpp
  outdir.cpp
)
