#!/usr/bin/env bash
# Merges the shard folders of a Table I array job into $PGO_OUT/merged (submit.sh makes it depend on
# the array job). Fails, naming them, when rows are missing.
#SBATCH --job-name=pgo-table1-merge
#SBATCH --cpus-per-task=1
#SBATCH --output=slurm-%j-merge.out
set -euo pipefail
pgo=${PGO:-target/release/pgo}
out=${PGO_OUT:-results/slurm}
exec "$pgo" table1 merge "$out"/shard-* --out "$out/merged"
