#!/bin/bash
# Slurm batch script for long hpc_mca runs: checkpoints, a clean stop before the time limit,
# resubmission of the next segment until the job is done.
#
#   sbatch --export=ALL,JOB=jobs/lamb_grid.toml,OUT=output/lamb_grid jobs/slurm.sbatch
#
# (JOB and OUT may be relative to the directory sbatch is called from; OUT defaults to the
# job's [output] dir. Paths must not contain commas: --export splits on them.)
#
# How a segment ends: Slurm sends SIGUSR1 to every task 5 minutes before the time limit
# (--signal; give more if writing a checkpoint of your job takes longer); hpc-mca agrees a stop at the next step boundary on all ranks, writes a
# checkpoint, prints "stopped on SIGUSR1 ..." and exits 0 with "stopped" set in
# OUT/summary.json. This script then submits the next segment, which resumes from the
# newest valid checkpoint. A finished run ("stopped": null) is not resubmitted; exit status
# 2 (bad input) or 3 (numerical failure) stops the chain with hpc-mca's one-line message,
# and so does a stop on SIGTERM (scancel, preemption). Before each segment the script checks
# that MPI sees as many ranks as Slurm started tasks (see LAUNCH below).
#
# Edit the #SBATCH lines (account, partition, tasks, time) and the set-up lines below.
#SBATCH --job-name=hpc_mca
#SBATCH --ntasks=4
#SBATCH --time=24:00:00
#SBATCH --signal=USR1@300
#SBATCH --output=%x-%j.log

# ---- site set-up (edit) -------------------------------------------------------------------
# module load python/3.11              # if Python comes from a module on this cluster
# source "$HOME/hpc_mca/.venv/bin/activate"   # the venv hpc_mca was installed into
PYTHON=${PYTHON:-python3}              # the venv's Python (after activation: python3)
HPC_MCA=${HPC_MCA:-hpc-mca}            # the venv's hpc-mca
# The launcher. The ranks of the mpich wheel's MPI find each other through PMI-1/PMI-2,
# which Slurm provides with --mpi=pmi2. With --mpi=pmix (the default on many clusters) or
# with another MPI's mpirun, each task either aborts in MPI_Init ("launcher not compatible
# with PMI1 client", "unsupported PMI version") or runs alone as a 1-rank copy of the job;
# the rank check below stops the latter before it starts. If your site has no pmi2 plugin
# (srun --mpi=list), use the venv's own launcher instead, which starts its ranks through
# Slurm itself: LAUNCH=("$(dirname "$(command -v "$PYTHON")")/mpiexec" -n "$SLURM_NTASKS").
LAUNCH=(srun --mpi=pmi2)
MAX_SEGMENTS=${MAX_SEGMENTS:-50}       # stop resubmitting after this many segments
CHECK_RANKS=${CHECK_RANKS:-1}          # 0: skip the rank-count check before each segment
# -------------------------------------------------------------------------------------------

set -u
JOB=${JOB:?set JOB=path/to/job.toml (sbatch --export=ALL,JOB=...,OUT=...)}
SEGMENT=${SEGMENT:-1}
# absolute paths, so that every segment finds the same files wherever it starts
JOB=$(realpath -e -- "$JOB") || { echo "== no such job file: $JOB"; exit 2; }
OUT=${OUT:-$("$PYTHON" -c 'import sys, tomllib
print(tomllib.load(open(sys.argv[1], "rb")).get("output", {}).get("dir", "output"))' "$JOB" 2>/dev/null)}
OUT=$(realpath -m -- "${OUT:-output/$(basename "$JOB" .toml)}")

# The script to resubmit. Slurm runs a copy of this file from its spool directory ($0 is
# that copy, deleted when the job ends), so resubmit the original: its absolute path is
# passed on from segment to segment; the first segment asks Slurm for it.
if [ -z "${HPC_MCA_SCRIPT:-}" ]; then
  HPC_MCA_SCRIPT=$(scontrol show job "$SLURM_JOB_ID" 2>/dev/null | sed -n 's/^ *Command=\([^ ]*\).*/\1/p' | head -n 1)
  case "$HPC_MCA_SCRIPT" in
    "" | "(null)") HPC_MCA_SCRIPT="" ;;
    /*) ;;
    *) HPC_MCA_SCRIPT="${SLURM_SUBMIT_DIR:-$PWD}/$HPC_MCA_SCRIPT" ;;
  esac
fi

RESTART=()
if compgen -G "$OUT/checkpoints/ckpt_*.h5" > /dev/null; then
  RESTART=(--restart latest)
fi
echo "== segment $SEGMENT of $JOB on ${SLURM_NTASKS:-?} tasks, job ${SLURM_JOB_ID:-?}," \
     "$(date -u +%FT%TZ) ${RESTART[*]+"${RESTART[*]}"}"

# Guard against P independent 1-rank runs: MPI must see as many ranks as Slurm started.
if [ "$CHECK_RANKS" != 0 ]; then
  if ! "${LAUNCH[@]}" "$PYTHON" -m hpc_mca.parallel.launcher --expect "${SLURM_NTASKS:-1}"; then
    echo "== the launcher does not start hpc_mca's MPI ranks as one job (see the error" \
         "above): not running, not resubmitting; edit LAUNCH in $HPC_MCA_SCRIPT"
    exit 2
  fi
fi

"${LAUNCH[@]}" "$HPC_MCA" run "$JOB" --out "$OUT" ${RESTART[@]+"${RESTART[@]}"}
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
  SIGTERM)   # scancel or preemption: the user or the site wants the chain to stop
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
       "resubmit with: sbatch --export=ALL,JOB=$JOB,OUT=$OUT,SEGMENT=$((SEGMENT + 1))" \
       "path/to/slurm.sbatch (or set HPC_MCA_SCRIPT to its absolute path)"
  exit 1
fi
echo "== stopped before the limit: submitting segment $((SEGMENT + 1)) ($HPC_MCA_SCRIPT)"
# the task count and job name are passed on: given on the first sbatch command line they
# would otherwise fall back to the #SBATCH lines (other sbatch options do: set them there)
sbatch --dependency="afterany:$SLURM_JOB_ID" --ntasks="$SLURM_NTASKS" \
  --job-name="$SLURM_JOB_NAME" \
  --export="ALL,JOB=$JOB,OUT=$OUT,SEGMENT=$((SEGMENT + 1)),HPC_MCA_SCRIPT=$HPC_MCA_SCRIPT" \
  "$HPC_MCA_SCRIPT"
