#!/usr/bin/env bash
# The whole test suite from a clean checkout: installs what is missing, builds the Release preset, runs ctest.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install_deps.sh
cmake --preset release >/dev/null
cmake --build --preset release
ctest --preset release "$@"
