#!/usr/bin/env bash
# Runs gtsam_pgo.py in the adapter's virtual environment (setup.sh makes it).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
[ -x "$here/.venv/bin/python" ] || { echo "adapters/gtsam/.venv is missing: run adapters/gtsam/setup.sh" >&2; exit 1; }
exec "$here/.venv/bin/python" "$here/gtsam_pgo.py" "$@"
