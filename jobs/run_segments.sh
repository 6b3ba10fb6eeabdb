#!/bin/bash
# Plain mpiexec driver for long runs without a batch system: runs the job in wall-time
# segments, each resuming from the newest valid checkpoint, until it is done.
#
#   jobs/run_segments.sh JOB.toml OUT_DIR [RANKS] [SEGMENT_WALLTIME]
#   jobs/run_segments.sh jobs/lamb_grid.toml output/lamb_grid 2 00:30:00
#
# Each segment runs "hpc-mca run ... --walltime SEGMENT_WALLTIME": hpc-mca stops before that
# limit at a step boundary, writes a checkpoint and exits 0 with "stopped" set in
# OUT/summary.json; the next segment resumes. A finished run ("stopped": null) ends the
# script with 0; exit status 2 (bad input) or 3 (numerical failure) ends it with that status.
# Stop it at any time with Ctrl-C or SIGTERM: the running segment checkpoints and stops
# (exit 0); start the script again to continue.
#
# Environment: PYTHON (default python3, the venv's), HPC_MCA (default hpc-mca), MPIEXEC
# (default: the mpiexec of the venv PYTHON belongs to; a system mpiexec, e.g. Open MPI's,
# would start RANKS independent 1-rank copies of the job, which the rank check refuses).
set -u
usage="usage: run_segments.sh JOB.toml OUT_DIR [RANKS] [HH:MM:SS]"
JOB=${1:?$usage}
OUT=${2:?$usage}
RANKS=${3:-2}
WALL=${4:-01:00:00}
PYTHON=${PYTHON:-python3}
HPC_MCA=${HPC_MCA:-hpc-mca}
MPIEXEC=${MPIEXEC:-$("$PYTHON" -m hpc_mca.parallel.launcher --mpiexec)}
CHECK_RANKS=${CHECK_RANKS:-1}

# Guard against RANKS independent 1-rank runs: MPI must see RANKS ranks.
if [ "$CHECK_RANKS" != 0 ]; then
  "$MPIEXEC" -n "$RANKS" "$PYTHON" -m hpc_mca.parallel.launcher --expect "$RANKS" || {
    echo "== $MPIEXEC does not start hpc_mca's MPI ranks as one job (see the error above)"
    exit 2
  }
fi

STOP=0
child=
# forward the stop to the run (hpc-mca checkpoints on SIGTERM); a background job of a
# script does not get the terminal's Ctrl-C itself
trap 'echo "== interrupted: the running segment checkpoints and stops"; STOP=1
      [ -n "$child" ] && kill -TERM "$child" 2>/dev/null' INT TERM
last_steps=-1
while :; do
  RESTART=()
  if compgen -G "$OUT/checkpoints/ckpt_*.h5" > /dev/null; then RESTART=(--restart latest); fi
  "$MPIEXEC" -n "$RANKS" "$HPC_MCA" run "$JOB" --out "$OUT" --walltime "$WALL" \
    ${RESTART[@]+"${RESTART[@]}"} &
  child=$!
  # wait returns early (> 128) when a trapped signal arrives: keep waiting for the run
  while :; do
    wait "$child"; rc=$?
    [ "$rc" -gt 128 ] && kill -0 "$child" 2>/dev/null && continue
    break
  done
  child=
  if [ "$rc" -ne 0 ]; then echo "== hpc-mca exited with $rc"; exit "$rc"; fi
  # "stopped" in summary.json: null when the run reached its end, else the reason
  read -r state steps < <("$PYTHON" -c 'import json, sys
s = json.load(open(sys.argv[1]))
print("finished" if s.get("stopped") is None else "stopped", s.get("steps", -1))' \
    "$OUT/summary.json" 2>/dev/null) \
    || { echo "== no readable $OUT/summary.json after exit 0"; exit 1; }
  if [ "$state" = finished ]; then echo "== job finished"; exit 0; fi
  [ "$STOP" = 1 ] && { echo "== stopped; run the script again to continue"; exit 0; }
  if [ "$steps" = "$last_steps" ]; then
    echo "== the segment made no progress (step $steps): is $WALL long enough to start" \
         "and write a checkpoint?"
    exit 1
  fi
  last_steps=$steps
done
