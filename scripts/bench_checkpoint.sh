#!/usr/bin/env bash
# Checkpoint throughput against the disk: a sequential dd write (1 MiB blocks, O_DIRECT, or fdatasync where the
# filesystem refuses O_DIRECT), then write_checkpoint/read_checkpoint of N particles (3D) on 1 and 2 ranks, in the
# same directory. Prints a table; asserts nothing.
#   scripts/bench_checkpoint.sh [BUILD_DIR (build-ckpt)] [N (1000000)] [REPEATS (4)]
# The write time includes the redistribution into id blocks, the checksum, H5Fflush, fsync and the rename (each
# repeat writes a new file; the previous one is removed outside the timing); the read
# includes validation and the checksum. Reads right after a write come from the page cache (no cache drop here).
set -euo pipefail
build=${1:-build-ckpt}
n=${2:-1000000}
reps=${3:-4}
exe=$build/write_test_checkpoint
[[ -x $exe ]] || { echo "error: $exe not built (cmake --build $build --target write_test_checkpoint)" >&2; exit 2; }
work=$build/bench_checkpoint
rm -rf "$work" && mkdir -p "$work"
# the project's MPI environment (tests/CMakeLists.txt): CMA single-copy is unusable in containers, and slow here
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_btl_vader_single_copy_mechanism=none
export OMP_NUM_THREADS=1

# dd's own rate, e.g. "512 MB/s" (MB = 10^6 bytes, as in the table below)
mode="oflag=direct"
if ! out=$(dd if=/dev/zero of="$work/dd.bin" bs=1M count=256 oflag=direct 2>&1); then
  mode="conv=fdatasync"
  out=$(dd if=/dev/zero of="$work/dd.bin" bs=1M count=256 conv=fdatasync 2>&1)
fi
rm -f "$work/dd.bin"
rate=$(echo "$out" | tail -1 | sed -E 's/.*, ([0-9.,]+ [kMG]?B\/s)$/\1/')
printf '%-34s %s\n' "dd bs=1M count=256 $mode" "$rate"
# first: the first cycle (every buffer touched for the first time); best: the best later cycle (buffers reused)
printf '%-6s %-10s %-8s %-12s %-11s %-9s %-11s %-11s %-9s\n' ranks particles data_MB first_wr_MB/s write_MB/s \
  write_s first_rd_MB/s read_MB/s read_s
for np in 1 2; do
  line=$(mpirun --oversubscribe -np $np "$exe" --out "$work" --particles "$n" --dim 3 --bench "$reps")
  eval "$(echo "$line" | tr ' ' '\n' | grep '=' )"
  printf '%-6s %-10s %-8s %-12s %-11s %-9s %-11s %-11s %-9s\n' "$ranks" "$particles" "$data_MB" \
    "$first_write_MBps" "$write_MBps" "$write_s" "$first_read_MBps" "$read_MBps" "$read_s"
done
rm -rf "$work"
