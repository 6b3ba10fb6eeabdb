#!/bin/bash
# PBS Pro / Torque batch script for long hpc_mca runs: checkpoints, a clean stop before the
# walltime, resubmission of the next segment until the job is done.
#
#   qsub -v JOB=jobs/lamb_grid.toml,OUT=output/lamb_grid jobs/pbs.sh
#
# (JOB and OUT may be relative to the directory qsub is called from; OUT defaults to the
# job's [output] dir. Paths must not contain commas: -v splits on them.)
#
# How a segment ends: PBS sends no warning signal before the walltime (only SIGTERM shortly
# before SIGKILL, too late for a checkpoint of a large run), so hpc-mca gets
# --walltime = the time left in this job minus MARGIN; it then agrees a stop at a step
# boundary on all ranks, writes a checkpoint and exits 0 with "stopped" set in
# OUT/summary.json, and this script submits the next segment with qsub (dependent on this
# job, so it starts after this one has ended), which resumes from the newest valid
# checkpoint. A finished run ("stopped": null) is not resubmitted; exit status 2 (bad input)
# or 3 (numerical failure) stops the chain with hpc-mca's one-line message, and so does a
# stop on SIGTERM (qdel, preemption). Before each segment the script checks that MPI sees
# as many ranks as PBS gave (see MPIEXEC below). Resources given on the qsub command line
# (-l) apply to the first segment only: put them in the #PBS lines.
#
# Edit the #PBS lines (queue, account, resources) and the set-up lines below. Torque:
#PBS -N hpc_mca
#PBS -l nodes=1:ppn=4
#PBS -l walltime=24:00:00
#PBS -j oe
# PBS Pro: replace the nodes line by (remove one '#'):
##PBS -l select=1:ncpus=4:mpiprocs=4

# ---- site set-up (edit) -------------------------------------------------------------------
# module load python/3.11              # if Python comes from a module on this cluster
# source "$HOME/hpc_mca/.venv/bin/activate"   # the venv hpc_mca was installed into
PYTHON=${PYTHON:-python3}              # the venv's Python (after activation: python3)
HPC_MCA=${HPC_MCA:-hpc-mca}            # the venv's hpc-mca
# The launcher: the venv's own mpiexec (MPICH's Hydra, from the mpich wheel). It reads the
# job's nodes from $PBS_NODEFILE and starts remote ranks over ssh. Do not use a system
# mpiexec/mpirun (e.g. Open MPI's after a module load): its processes cannot join the
# wheel's MPI and each would run alone as a 1-rank copy of the job (the rank check below
# stops that before it starts).
MPIEXEC=${MPIEXEC:-$("$PYTHON" -m hpc_mca.parallel.launcher --mpiexec)}
WALLTIME=${WALLTIME:-24:00:00}         # fallback if qstat cannot tell: keep = #PBS walltime
MARGIN=${MARGIN:-600}                  # s kept free at the end: start-up, checkpoint, qsub
MAX_SEGMENTS=${MAX_SEGMENTS:-50}       # stop resubmitting after this many segments
CHECK_RANKS=${CHECK_RANKS:-1}          # 0: skip the rank-count check before each segment
# -------------------------------------------------------------------------------------------

set -u
cd "${PBS_O_WORKDIR:-$PWD}" || exit 2
JOB=${JOB:?set JOB=path/to/job.toml (qsub -v JOB=...,OUT=...)}
SEGMENT=${SEGMENT:-1}
JOB=$(realpath -e -- "$JOB") || { echo "== no such job file: $JOB"; exit 2; }
OUT=${OUT:-$("$PYTHON" -c 'import sys, tomllib
print(tomllib.load(open(sys.argv[1], "rb")).get("output", {}).get("dir", "output"))' "$JOB" 2>/dev/null)}
OUT=$(realpath -m -- "${OUT:-output/$(basename "$JOB" .toml)}")
NP=${NP:-$(wc -l < "${PBS_NODEFILE:-/dev/null}")}
[ "${NP:-0}" -ge 1 ] 2>/dev/null || NP=1

# qstat -f folds long lines (continuations start with a tab): unfold before reading fields
job_field() {
  qstat -f "${PBS_JOBID:-}" 2>/dev/null | sed -e ':a' -e 'N' -e '$!ba' -e 's/\n\t//g' \
    | sed -n "s/^ *$1 = //p" | head -n 1
}
# [[DD:]HH:]MM:SS or plain seconds -> seconds
to_seconds() {
  local IFS=: s=0 part
  for part in $1; do s=$((s * 60 + 10#$part)); done
  echo "$s"
}
hms() { printf '%02d:%02d:%02d' $(($1 / 3600)) $(($1 % 3600 / 60)) $(($1 % 60)); }

# The script to resubmit. PBS runs a copy of this file from its spool directory, so
# resubmit the original: its absolute path is passed on from segment to segment; the first
# segment reads it from the job's submit arguments (the last word; PBS Pro:
# Submit_arguments, Torque: submit_args), or give it: qsub -v ...,HPC_MCA_SCRIPT=$PWD/jobs/pbs.sh
if [ -z "${HPC_MCA_SCRIPT:-}" ]; then
  args=$(job_field Submit_arguments)
  [ -n "$args" ] || args=$(job_field submit_args)
  HPC_MCA_SCRIPT=${args##* }
  case "$HPC_MCA_SCRIPT" in
    "") ;;
    /*) ;;
    *) HPC_MCA_SCRIPT="${PBS_O_WORKDIR:-$PWD}/$HPC_MCA_SCRIPT" ;;
  esac
fi

limit=$(job_field Resource_List.walltime)
limit=$(to_seconds "${limit:-$WALLTIME}")
segment_wall=$((limit - SECONDS - MARGIN))
if [ "$segment_wall" -lt 60 ]; then
  echo "== walltime $(hms "$limit") leaves less than a minute after MARGIN=$MARGIN s"
  exit 2
fi

RESTART=()
if compgen -G "$OUT/checkpoints/ckpt_*.h5" > /dev/null; then
  RESTART=(--restart latest)
fi
echo "== segment $SEGMENT of $JOB on $NP ranks, job ${PBS_JOBID:-?}, $(date -u +%FT%TZ)," \
     "stop by $(hms "$segment_wall") ${RESTART[*]+"${RESTART[*]}"}"

# Guard against P independent 1-rank runs: MPI must see as many ranks as PBS gave.
if [ "$CHECK_RANKS" != 0 ]; then
  if ! "$MPIEXEC" -n "$NP" "$PYTHON" -m hpc_mca.parallel.launcher --expect "$NP"; then
    echo "== the launcher does not start hpc_mca's MPI ranks as one job (see the error" \
         "above): not running, not resubmitting; check MPIEXEC in ${HPC_MCA_SCRIPT:-pbs.sh}"
    exit 2
  fi
fi

"$MPIEXEC" -n "$NP" "$HPC_MCA" run "$JOB" --out "$OUT" --walltime "$(hms "$segment_wall")" \
  ${RESTART[@]+"${RESTART[@]}"}
rc=$?
if [ "$rc" -ne 0 ]; then
  echo "== hpc-mca exited with $rc: not resubmitting (see the error above)"
  exit "$rc"
fi
# "stopped" in summary.json: null when the run reached its end, else the reason
state=$("$PYTHON" -c 'import json, sys
s = json.load(open(sys.argv[1])).get("stopped")
print("finished" if s is None else s)' "$OUT/summary.json" 2>/dev/null) \
  || { echo "== no readable $OUT/summary.json after exit 0: not resubmitting"; exit 1; }
case "$state" in
  finished)
    echo "== job finished"
    exit 0 ;;
  SIGTERM)   # qdel or preemption: the user or the site wants the chain to stop
    echo "== stopped on SIGTERM: not resubmitting; to go on, submit this script again" \
         "with the same JOB and OUT (it resumes from the newest checkpoint)"
    exit 0 ;;
esac
if [ "$SEGMENT" -ge "$MAX_SEGMENTS" ]; then
  echo "== stopped after $SEGMENT segments (MAX_SEGMENTS): resubmit by hand to go on"
  exit 0
fi
if [ -z "$HPC_MCA_SCRIPT" ] || [ ! -f "$HPC_MCA_SCRIPT" ]; then
  echo "== cannot find this script's original to resubmit ('${HPC_MCA_SCRIPT}');" \
       "resubmit with: qsub -v JOB=$JOB,OUT=$OUT,SEGMENT=$((SEGMENT + 1))" \
       "path/to/pbs.sh (or set HPC_MCA_SCRIPT to its absolute path)"
  exit 1
fi
echo "== stopped before the limit: submitting segment $((SEGMENT + 1)) ($HPC_MCA_SCRIPT)"
qsub -W "depend=afterany:${PBS_JOBID}" \
  -v "JOB=$JOB,OUT=$OUT,SEGMENT=$((SEGMENT + 1)),HPC_MCA_SCRIPT=$HPC_MCA_SCRIPT" \
  "$HPC_MCA_SCRIPT"
