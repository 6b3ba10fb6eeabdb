#!/bin/bash
# Plain mpirun driver for long runs without a batch system: runs the job in wall-time
# segments, each resuming from the newest valid checkpoint, until it is done.
#
#   jobs/run_segments.sh JOB.toml OUT_DIR [RANKS] [SEGMENT_WALLTIME]
#   jobs/run_segments.sh jobs/lamb_grid.toml output/lamb_grid 2 00:30:00
#
# Stop it at any time with Ctrl-C / SIGTERM: the run in progress checkpoints and exits 0;
# start the script again to continue.
set -u
JOB=${1:?usage: run_segments.sh JOB.toml OUT_DIR [RANKS] [HH:MM:SS]}
OUT=${2:?usage: run_segments.sh JOB.toml OUT_DIR [RANKS] [HH:MM:SS]}
RANKS=${3:-2}
WALL=${4:-01:00:00}
MPIEXEC=${MPIEXEC:-mpiexec}
HPC_MCA=${HPC_MCA:-hpc-mca}
trap 'echo "== interrupted: the running segment checkpoints and stops"; STOP=1' INT TERM
STOP=0
while :; do
  RESTART=()
  if compgen -G "$OUT/checkpoints/ckpt_*.h5" > /dev/null; then RESTART=(--restart latest); fi
  "$MPIEXEC" -n "$RANKS" "$HPC_MCA" run "$JOB" --out "$OUT" --walltime "$WALL" "${RESTART[@]}" &
  wait $! || { rc=$?; [ "$STOP" = 1 ] && wait; echo "== exit code $rc"; exit "$rc"; }
  if grep -q '"stopped": null' "$OUT/summary.json"; then echo "== job finished"; exit 0; fi
  [ "$STOP" = 1 ] && { echo "== stopped; run the script again to continue"; exit 0; }
done
