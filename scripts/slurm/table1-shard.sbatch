#!/usr/bin/env bash
# One shard of a Table I sweep per array task. Submit with submit.sh (or sbatch --array=0-(N-1)).
#
# Slurm numbers array tasks from 0 (SLURM_ARRAY_TASK_ID = 0 .. N-1, SLURM_ARRAY_TASK_COUNT = N);
# `pgo table1 --shard k/n` numbers shards from 1, so task i runs shard i+1 of N. Each task writes its
# own folder, $PGO_OUT/shard-<k>; merge.sbatch combines them.
#
# Environment: PGO (the pgo binary, default target/release/pgo), PGO_OUT (output root, default
# results/slurm), PGO_TABLE1_ARGS (extra arguments of `pgo table1`, e.g. "--quick" or
# "--trials-per-level 30 --data-dir ...").
#SBATCH --job-name=pgo-table1
#SBATCH --cpus-per-task=1
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?run as an array job (sbatch --array=0-N)}"
: "${SLURM_ARRAY_TASK_COUNT:?run as an array job (sbatch --array=0-N)}"
pgo=${PGO:-target/release/pgo}
out=${PGO_OUT:-results/slurm}
k=$((SLURM_ARRAY_TASK_ID + 1))
n=$SLURM_ARRAY_TASK_COUNT
# shellcheck disable=SC2086 # PGO_TABLE1_ARGS is a list of arguments.
exec "$pgo" table1 ${PGO_TABLE1_ARGS:-} --shard "$k/$n" --jobs "${SLURM_CPUS_PER_TASK:-1}" \
  --out "$out/shard-$k"
