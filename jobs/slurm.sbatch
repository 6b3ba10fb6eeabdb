#!/bin/bash
# Slurm batch script for long hpc_mca runs: checkpoints, clean stop before the time limit,
# automatic resubmission until the job is done.
#
#   sbatch --export=ALL,JOB=jobs/lamb_grid.toml,OUT=output/lamb_grid jobs/slurm.sbatch
#
# Slurm sends SIGUSR1 to every task 5 minutes before the limit (--signal); hpc-mca then
# agrees a stop at the next step boundary, writes a checkpoint and exits 0, and this script
# resubmits itself; the next segment resumes from the newest valid checkpoint.
#SBATCH --job-name=hpc_mca
#SBATCH --ntasks=4
#SBATCH --time=24:00:00
#SBATCH --signal=USR1@300
#SBATCH --open-mode=append
#SBATCH --output=hpc_mca-%x.log
set -u
JOB=${JOB:?set JOB=path/to/job.toml}
OUT=${OUT:-output/$(basename "$JOB" .toml)}
HPC_MCA=${HPC_MCA:-hpc-mca}
MAX_SEGMENTS=${MAX_SEGMENTS:-50}
SEGMENT=${SEGMENT:-1}

RESTART=()
if compgen -G "$OUT/checkpoints/ckpt_*.h5" > /dev/null; then
  RESTART=(--restart latest)
fi
echo "== segment $SEGMENT of $JOB on $SLURM_NTASKS tasks, $(date -u +%FT%TZ) ${RESTART[*]}"
srun "$HPC_MCA" run "$JOB" --out "$OUT" "${RESTART[@]}"
rc=$?
if [ "$rc" -ne 0 ]; then
  echo "== hpc-mca exited with $rc: not resubmitting (see the error above)"
  exit "$rc"
fi
if grep -q '"stopped": null' "$OUT/summary.json"; then
  echo "== job finished"
elif [ "$SEGMENT" -lt "$MAX_SEGMENTS" ]; then
  echo "== stopped before the limit: resubmitting"
  sbatch --export=ALL,JOB="$JOB",OUT="$OUT",SEGMENT=$((SEGMENT + 1)) "$0"
fi
