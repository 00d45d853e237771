#!/usr/bin/env bash
# Submits a sharded Table I sweep: an array of N shard tasks, then a merge that runs once all of them
# succeeded. Usage (from the repository root, after `cargo build --release`):
#
#   scripts/slurm/submit.sh N [pgo table1 arguments...]
#   e.g. scripts/slurm/submit.sh 16 --trials-per-level 30
#
# Environment: PGO_OUT (default results/slurm), PGO (default target/release/pgo), and any sbatch
# options through SBATCH_* variables (e.g. SBATCH_PARTITION). Prints the two job ids.
set -euo pipefail
n=${1:?usage: submit.sh N [pgo table1 arguments...]}
shift
here=$(cd "$(dirname "$0")" && pwd)
export PGO_OUT=${PGO_OUT:-results/slurm}
export PGO=${PGO:-target/release/pgo}
export PGO_TABLE1_ARGS="$*"
mkdir -p "$PGO_OUT"
array=$(sbatch --parsable --chdir="$PWD" --array="0-$((n - 1))" --export=ALL "$here/table1-shard.sbatch")
merge=$(sbatch --parsable --chdir="$PWD" --dependency="afterok:${array%%;*}" --export=ALL "$here/merge.sbatch")
echo "array job ${array%%;*} ($n shards), merge job ${merge%%;*}"
