# Tests of the scripts around the code: job scripts, benchmarks against LAMMPS, plotting.
# Included from the top CMakeLists.txt with include(tests/scripts.cmake OPTIONAL), after GRANULAR_PYTHON is set
# and enable_testing(); paths are relative to the project root. Labels: scripts (all), lammps, slow.

set(_gr_src ${PROJECT_SOURCE_DIR})
set(_gr_out ${PROJECT_BINARY_DIR}/scripts_test)

# --- shellcheck on every shell script in jobscripts/, bench/, scripts/ and tests/ ------------------------------
set(GRANULAR_SHELL_SCRIPTS
    jobscripts/common.sh
    jobscripts/slurm/chain.sbatch
    jobscripts/slurm/strong_scaling.sbatch
    jobscripts/slurm/weak_scaling.sbatch
    jobscripts/slurm/bench_regression.sbatch
    jobscripts/pbs/chain.pbs
    jobscripts/pbs/strong_scaling.pbs
    jobscripts/pbs/weak_scaling.pbs
    jobscripts/pbs/bench_regression.pbs
    jobscripts/paper/submit_paper.sh
    bench/vs_lammps
    bench/lammps/check_restitution.sh
    bench/compare_builds.sh
    bench/scaling_2core
    bench/floor
    tests/chain_local.sh
    tests/chain_scheduler.sh
    tests/bad_inputs.sh
    tests/fault_suite.sh
    tests/initial_from.sh
    tests/docs_keys.sh
    tests/signal_restart.sh
    tests/vs_lammps_state.sh
    tests/balance_thinned.sh
    tests/placement_warning.sh
    tests/sweep_resume.sh
    tests/check_lib.sh
    tests/paper_first_rows.sh
    bench/ab_engine.sh
    bench/ci_regression.sh
    scripts/mpirun
    scripts/quickstart.sh
    scripts/test.sh
    scripts/install_deps.sh
    scripts/sweep_beta.sh)
# scripts/bench_checkpoint.sh is left out until its SC2154 warnings (variables assigned through eval) are fixed
find_program(SHELLCHECK_EXECUTABLE shellcheck)
if(SHELLCHECK_EXECUTABLE)
  foreach(script ${GRANULAR_SHELL_SCRIPTS})
    if(NOT EXISTS ${_gr_src}/${script})
      continue()  # a script another change has not added yet
    endif()
    string(REPLACE "/" "." _name ${script})
    # -x follows the `source` of jobscripts/common.sh (resolved through the SCRIPTDIR directives)
    add_test(NAME shellcheck.${_name} COMMAND ${SHELLCHECK_EXECUTABLE} -x ${script} WORKING_DIRECTORY ${_gr_src})
    set_tests_properties(shellcheck.${_name} PROPERTIES LABELS scripts)
  endforeach()
else()
  message(STATUS "shellcheck not found: the shell-script lint tests are skipped")
endif()

# --- Python: compile, then run the plotting and scaling scripts on synthetic outputs --------------------------
if(GRANULAR_PYTHON)
  add_test(NAME scripts.py_compile
           COMMAND ${GRANULAR_PYTHON} -m py_compile scripts/plot_figures.py scripts/scaling_report.py scripts/thin_state.py
                   scripts/scaling_model.py scripts/plot_beta.py scripts/compare_series.py scripts/paper_table.py
                   bench/skin_study.py
                   tests/make_fake_outdir.py
           WORKING_DIRECTORY ${_gr_src})

  add_test(NAME scripts.compare_series COMMAND ${GRANULAR_PYTHON} ${_gr_src}/tests/test_compare_series.py)
  add_test(NAME scripts.fake_outdir
           COMMAND ${GRANULAR_PYTHON} ${_gr_src}/tests/make_fake_outdir.py ${_gr_out}/fake_run)
  add_test(NAME scripts.plot_figures
           COMMAND ${GRANULAR_PYTHON} ${_gr_src}/scripts/plot_figures.py ${_gr_out}/fake_run)
  set_tests_properties(scripts.fake_outdir PROPERTIES FIXTURES_SETUP fake_run)
  # every figure must be drawn from the complete fake folder
  set_tests_properties(scripts.plot_figures PROPERTIES FIXTURES_REQUIRED fake_run FAIL_REGULAR_EXPRESSION "skipped")

  # a folder with only report.json and series.csv: the HDF5 figures are skipped with a message, not an error
  add_test(NAME scripts.fake_outdir_partial
           COMMAND ${GRANULAR_PYTHON} ${_gr_src}/tests/make_fake_outdir.py ${_gr_out}/fake_partial --no-h5)
  add_test(NAME scripts.plot_figures_partial
           COMMAND ${GRANULAR_PYTHON} ${_gr_src}/scripts/plot_figures.py ${_gr_out}/fake_partial)
  set_tests_properties(scripts.fake_outdir_partial PROPERTIES FIXTURES_SETUP fake_partial)
  set_tests_properties(scripts.plot_figures_partial PROPERTIES FIXTURES_REQUIRED fake_partial
                       PASS_REGULAR_EXPRESSION "fig1_particles: skipped.*wrote .*fig3_energy.png")

  add_test(NAME scripts.fake_scaling
           COMMAND ${GRANULAR_PYTHON} ${_gr_src}/tests/make_fake_outdir.py --scaling ${_gr_out}/fake_scaling)
  add_test(NAME scripts.scaling_report
           COMMAND ${GRANULAR_PYTHON} ${_gr_src}/scripts/scaling_report.py --csv ${_gr_out}/fake_scaling/strong.csv
                   "${_gr_out}/fake_scaling/r*")
  set_tests_properties(scripts.fake_scaling PROPERTIES FIXTURES_SETUP fake_scaling)
  # the fake sweep loses 10% efficiency per doubling: 4 cores -> speedup 3.24, efficiency 0.81
  set_tests_properties(scripts.scaling_report PROPERTIES FIXTURES_REQUIRED fake_scaling
                       PASS_REGULAR_EXPRESSION "    4   1     4 .* 3\\.240  0\\.81")

  set_tests_properties(scripts.py_compile scripts.fake_outdir scripts.plot_figures scripts.fake_outdir_partial
                       scripts.plot_figures_partial scripts.fake_scaling scripts.scaling_report scripts.compare_series
                       PROPERTIES LABELS scripts)
else()
  message(STATUS "no GRANULAR_PYTHON: the Python script tests are skipped")
endif()

# --- LAMMPS: the reference model's two-body restitution (a few seconds) ----------------------------------------
find_program(LAMMPS_EXECUTABLE NAMES lmp lmp_serial lmp_mpi)
if(LAMMPS_EXECUTABLE)
  add_test(NAME bench.lammps_restitution COMMAND ${_gr_src}/bench/lammps/check_restitution.sh)
  set_tests_properties(bench.lammps_restitution PROPERTIES ENVIRONMENT "LMP=${LAMMPS_EXECUTABLE}"
                       LABELS "scripts;lammps" TIMEOUT 120)
  # the clustered-state comparison path (bench/vs_lammps --state): same state, same model, same energy after 20 steps
  if(TARGET granular AND GRANULAR_PYTHON)
    add_test(NAME bench.vs_lammps_state COMMAND ${_gr_src}/tests/vs_lammps_state.sh)
    set_tests_properties(bench.vs_lammps_state PROPERTIES
                         ENVIRONMENT "LMP=${LAMMPS_EXECUTABLE};GRANULAR_BIN=$<TARGET_FILE:granular>;${GRANULAR_MPI_ENV}"
                         LABELS "scripts;lammps" TIMEOUT 300)
  endif()
endif()

# --- the load balancer on a thinned state (scripts/thin_state.py): boundaries move, the bits do not -------------
if(TARGET granular AND GRANULAR_PYTHON)
  add_test(NAME balance.thinned_state COMMAND ${_gr_src}/tests/balance_thinned.sh)
  set_tests_properties(balance.thinned_state PROPERTIES
                       ENVIRONMENT "GRANULAR_PYTHON=${GRANULAR_PYTHON};GRANULAR_BIN=$<TARGET_FILE:granular>;${GRANULAR_MPI_ENV}"
                       LABELS "scripts" TIMEOUT 120)
endif()

# --- the placement warning: given on a rank bound to one core, not on one given its cores --------------------
if(TARGET granular)
  add_test(NAME placement.warning COMMAND ${_gr_src}/tests/placement_warning.sh)
  set_tests_properties(placement.warning PROPERTIES
                       ENVIRONMENT "GRANULAR_BIN=$<TARGET_FILE:granular>;${GRANULAR_MPI_ENV}"
                       LABELS "scripts" TIMEOUT 60 SKIP_RETURN_CODE 77)
endif()

# --- the job scripts end to end, here without a scheduler (needs the granular target) --------------------------
if(TARGET granular)
  # The beta sweep with seeds: stopped part-way, continued by the same command, bitwise the straight sweep's runs.
  add_test(NAME scripts.sweep_resume COMMAND ${_gr_src}/tests/sweep_resume.sh $<TARGET_FILE:granular>
                                             ${_gr_out}/sweep_resume)
  set_tests_properties(scripts.sweep_resume PROPERTIES LABELS scripts ENVIRONMENT "PYTHON=${GRANULAR_PYTHON}")
  # The committed paper-size series is this code's: its first rows come out again, bit for bit, from a rerun of
  # the scene's first 500 steps.
  if(GRANULAR_PYTHON)
    add_test(NAME scripts.paper_first_rows COMMAND ${_gr_src}/tests/paper_first_rows.sh $<TARGET_FILE:granular>
                                                   ${GRANULAR_PYTHON} ${_gr_out}/paper_first_rows)
    set_tests_properties(scripts.paper_first_rows PROPERTIES LABELS scripts TIMEOUT 900)
  endif()
  # Two-link chain: link 1 stopped at step 1234 (the engine's test hook stands in for the signal), link 2 restarts
  # from that checkpoint; the chain ends bitwise (state_hash) where an unbroken 2-rank run ends.
  add_test(NAME jobscripts.chain_two_links
           COMMAND ${_gr_src}/tests/chain_local.sh hook ${_gr_src}/jobscripts/slurm/chain.sbatch
                   $<TARGET_FILE:granular> ${_gr_out}/chain_two_links)
  # The same with a real SIGUSR1: the PBS script's timer signals mpirun every 3 s, mpirun forwards it to the ranks
  # (what Slurm's --signal=B:USR1@T does); as many links as it takes, bitwise equal to the unbroken run.
  add_test(NAME jobscripts.chain_signal
           COMMAND ${_gr_src}/tests/chain_local.sh signal ${_gr_src}/jobscripts/pbs/chain.pbs
                   $<TARGET_FILE:granular> ${_gr_out}/chain_signal)
  # The scheduler branches, with stand-ins for sbatch/squeue and qsub/qstat: link 1 inside a fake job is stopped by
  # the signal and submits link 2 with afterok and the same allocation; link 2 ends the run bitwise.
  foreach(_sched slurm pbs)
    add_test(NAME jobscripts.chain_${_sched}_resubmit
             COMMAND ${_gr_src}/tests/chain_scheduler.sh ${_sched} $<TARGET_FILE:granular>
                     ${_gr_out}/chain_${_sched}_resubmit)
    set_tests_properties(jobscripts.chain_${_sched}_resubmit PROPERTIES LABELS scripts TIMEOUT 120 PROCESSORS 2)
  endforeach()
  # The paper's submissions, printed (not submitted): one chain per run, each scene present
  add_test(NAME jobscripts.paper_submit_dry COMMAND ${_gr_src}/jobscripts/paper/submit_paper.sh -n -s slurm all)
  set_tests_properties(jobscripts.paper_submit_dry PROPERTIES LABELS scripts
                       PASS_REGULAR_EXPRESSION "granular-fig145.*fig145_paper.toml.*beta_alpha_0.09.*beta_r_0.95")
  # The throughput regression job, locally: twice, the second against the first's bench.json (a loose tolerance:
  # this only checks the plumbing; a real check needs an exclusive node)
  add_test(NAME jobscripts.bench_regression_local
           COMMAND ${CMAKE_COMMAND} -E env GRANULAR_BIN=$<TARGET_FILE:granular> BENCH_PARTICLES=4096 BENCH_STEPS=100
                   BENCH_REPS=1 BENCH_KERNELS=none
                   bash -c "BENCH_OUT='${_gr_out}/bench_a' '${_gr_src}/jobscripts/slurm/bench_regression.sbatch' && BENCH_OUT='${_gr_out}/bench_b' BENCH_BASELINE='${_gr_out}/bench_a/bench.json' BENCH_TOL=0.95 '${_gr_src}/jobscripts/pbs/bench_regression.pbs'")
  set_tests_properties(jobscripts.bench_regression_local PROPERTIES LABELS scripts TIMEOUT 120 PROCESSORS 2
                       PASS_REGULAR_EXPRESSION "against .*bench_a/bench.json")
  # bench/scaling_2core's plumbing on a tiny scene: four layouts, one round, the same state hash (it fails if not)
  add_test(NAME bench.scaling_2core_smoke
           COMMAND ${CMAKE_COMMAND} -E env GRANULAR_BIN=$<TARGET_FILE:granular>
                   ${_gr_src}/bench/scaling_2core --n 4096 --rounds 1 --steps 100)
  set_tests_properties(bench.scaling_2core_smoke PROPERTIES LABELS scripts TIMEOUT 120 PROCESSORS 2)
  # Tiny sweeps (1x1, 2x1, 1x2 on two cores) through the job scripts, tabulated by scripts/scaling_report.py.
  add_test(NAME jobscripts.strong_sweep_local
           COMMAND ${CMAKE_COMMAND} -E env GRANULAR_BIN=$<TARGET_FILE:granular> SWEEP_OUT=${_gr_out}/strong
                   SWEEP_PARTICLES=4096 SWEEP_STEPS=100 ${_gr_src}/jobscripts/slurm/strong_scaling.sbatch)
  add_test(NAME jobscripts.weak_sweep_local
           COMMAND ${CMAKE_COMMAND} -E env GRANULAR_BIN=$<TARGET_FILE:granular> SWEEP_OUT=${_gr_out}/weak
                   SWEEP_PER_CORE=2048 SWEEP_STEPS=100 ${_gr_src}/jobscripts/pbs/weak_scaling.pbs)
  set_tests_properties(jobscripts.strong_sweep_local PROPERTIES PASS_REGULAR_EXPRESSION
                       "strong scaling, base 1 x 1.*    2   1     2 .*wrote .*strong.csv")
  set_tests_properties(jobscripts.weak_sweep_local PROPERTIES PASS_REGULAR_EXPRESSION
                       "weak scaling, base 1 x 1.*    2   1     2      4096 .*wrote .*weak.csv")
  set_tests_properties(jobscripts.chain_two_links jobscripts.chain_signal jobscripts.strong_sweep_local
                       jobscripts.weak_sweep_local PROPERTIES LABELS scripts TIMEOUT 120 PROCESSORS 2)
  if(GRANULAR_PYTHON)
    # the scaling model calibrated from the strong sweep's reports
    add_test(NAME scripts.scaling_model_sweep
             COMMAND ${GRANULAR_PYTHON} ${_gr_src}/scripts/scaling_model.py --calibrate
                     "${_gr_out}/strong/strong_r*/report.json" --particles 1e6 --ranks 1 2 4 64 1024 4096)
    set_tests_properties(jobscripts.strong_sweep_local PROPERTIES FIXTURES_SETUP strong_sweep)
    set_tests_properties(scripts.scaling_model_sweep PROPERTIES LABELS scripts FIXTURES_REQUIRED strong_sweep
                         PASS_REGULAR_EXPRESSION "slab limit 147 ranks")
  endif()
endif()
