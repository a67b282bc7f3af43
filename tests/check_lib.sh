# shellcheck shell=bash
# The helpers of the script tests: source it. check NAME CONDITION prints ok/FAIL and sets fail=1 on a failure
# (CONDITION is eval'd); hash_of DIR prints the state_hash of DIR/report.json (nothing when there is none).
# shellcheck disable=SC2034  # read by the sourcing script
fail=0
check() {
  if eval "$2"; then echo "ok: $1"; else
    echo "FAIL: $1"
    fail=1
  fi
}
hash_of() { sed -n 's/.*"state_hash": "\([0-9a-f]*\)".*/\1/p' "$1/report.json" 2>/dev/null; }
# checks_done NAME WORK KEEP: prints NAME's verdict, removes WORK after a pass unless KEEP (a work folder the caller
# was given) is non-empty, and exits with the verdict
checks_done() {
  if [[ $fail -eq 0 ]]; then
    echo "$1: passed"
    [[ -z $3 ]] && rm -rf "$2"
  else
    echo "$1: failed (outputs in $2)"
  fi
  exit "$fail"
}
