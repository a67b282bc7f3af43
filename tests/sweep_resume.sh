#!/usr/bin/env bash
# scripts/sweep_beta.sh with seeds, stopped and continued: a sweep whose first run is stopped part-way (the
# engine's test hook stands in for a signal or the budget) exits 10; the same command then continues that run
# from its checkpoint and runs the rest, and every run ends bitwise where the same sweep run straight through ends.
# The per-run and per-value tables hold every run and value, and plot_beta.py draws them (with PYTHON set to a
# python3 that has matplotlib); a spent budget (-W) stops before any run.
#
# Usage: tests/sweep_resume.sh GRANULAR [WORKDIR]
set -uo pipefail
bin=${1:?usage: sweep_resume.sh GRANULAR [WORKDIR]}
work=${2:-$(mktemp -d)}
here=$(cd "$(dirname "$0")" && pwd)
sweep=$here/../scripts/sweep_beta.sh
rm -rf "$work"
mkdir -p "$work"
# shellcheck source=SCRIPTDIR/check_lib.sh
source "$here/check_lib.sh"
args=(-b "$bin" -p 1000 -t 2 -x analysis.fit_start=0.2 -S "1 2" alpha 0.05 0.09)
export OMP_NUM_THREADS=1

"$sweep" -o "$work/straight" "${args[@]}" > "$work/straight.log" 2>&1
rc=$?
check "the straight sweep exits 0 (got $rc)" "[[ $rc -eq 0 ]]"

rc=0
GRANULAR_TEST_HOOKS=signal_at_step=2000 "$sweep" -o "$work/broken" "${args[@]}" > "$work/broken1.log" 2>&1 || rc=$?
check "a sweep whose run stopped early exits 10 (got $rc)" "[[ $rc -eq 10 ]]"
check "it says how to continue" "grep -q 'the same command continues it' '$work/broken1.log'"
check "only the first run was started" "[[ -d '$work/broken/alpha_0.05_s1' && ! -d '$work/broken/alpha_0.05_s2' ]]"
rc=0
"$sweep" -o "$work/broken" "${args[@]}" > "$work/broken2.log" 2>&1 || rc=$?
check "the same command finishes the sweep (got $rc)" "[[ $rc -eq 0 ]]"
check "the stopped run continued from its checkpoint" "grep -q 'alpha = 0.05, seed 1 .*continued from its newest checkpoint' '$work/broken2.log'"
for d in alpha_0.05_s1 alpha_0.05_s2 alpha_0.09_s1 alpha_0.09_s2; do
  a=$(hash_of "$work/straight/$d")
  b=$(hash_of "$work/broken/$d")
  check "$d ends where the straight sweep's run ends ($b vs $a)" "[[ -n '$a' && '$a' == '$b' ]]"
done
check "the seeds differ" "[[ '$(hash_of "$work/straight/alpha_0.05_s1")' != '$(hash_of "$work/straight/alpha_0.05_s2")' ]]"
rc=0
"$sweep" -o "$work/broken" "${args[@]}" > "$work/again.log" 2>&1 || rc=$?
check "a finished sweep runs nothing again" "[[ $rc -eq 0 ]] && [[ \$(grep -c 'done before' '$work/again.log') -eq 4 ]]"
check "the per-run table has a row per run" "[[ \$(wc -l < '$work/broken/beta_alpha.csv') -eq 5 ]]"
check "the per-value table has a row per value with the seeds' spread" \
  "[[ \$(wc -l < '$work/broken/beta_alpha_summary.csv') -eq 3 ]] && grep -Eq '^0.09,2,[0-9.]+,[0-9.]+,' '$work/broken/beta_alpha_summary.csv'"
python3 "$here/../scripts/paper_table.py" "$here/../docs/results/fig145_paper" --fig3a "$work/broken" > "$work/table.md" 2>&1
check "paper_table.py gives a Fig. 3a row per value, with the seeds' spread" \
  "[[ \$(grep -c '^| beta, Fig. 3a: alpha = ' '$work/table.md') -eq 2 ]] && grep -q '^| beta, Fig. 3a: alpha = 0.09 (r = 0.43) | 1.4-1.5 | [0-9.]*; last decade [0-9.]* +- [0-9.]* | seeds. s.d. [0-9.]* (2 seeds) |' '$work/table.md'"
if [[ -n ${PYTHON:-} ]] && "$PYTHON" -c 'import matplotlib, numpy' 2> /dev/null; then
  "$PYTHON" "$here/../scripts/plot_beta.py" "$work/broken" alpha > "$work/plot.log" 2>&1
  check "plot_beta.py draws Fig. 3 from the table" "[[ -s '$work/broken/fig3_beta_alpha.png' ]]"
fi
rc=0
"$sweep" -o "$work/budget" -W 1 "${args[@]}" > "$work/budget.log" 2>&1 || rc=$?
check "a spent budget stops the sweep before any run, exit 10 (got $rc)" "[[ $rc -eq 10 && ! -d '$work/budget/alpha_0.05_s1' ]]"
rc=0
"$sweep" -o "$work/bad" -b "$bin" -S "1 x" alpha 0.05 > "$work/bad.log" 2>&1 || rc=$?
check "a bad seed is refused with exit 2 (got $rc)" "[[ $rc -eq 2 ]]"
checks_done "sweep_resume" "$work" "${2:-}"
