#!/usr/bin/env bash
# Newcomer's first run: installs what is missing, builds the Release preset, runs the default scene on 2 ranks and
# draws the paper's figures of it into out/.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install_deps.sh
cmake --preset release >/dev/null
cmake --build --preset release
OMP_NUM_THREADS=1 scripts/mpirun -np 2 build/app/granular run --overwrite --out out "$@"
/usr/bin/python3 scripts/plot_figures.py out || echo "(figures skipped: see the message above)"
