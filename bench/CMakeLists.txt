find_package(benchmark 1.5 REQUIRED)
