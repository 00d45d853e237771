#!/usr/bin/env bash
# Makes adapters/gtsam runnable: a virtual environment in adapters/gtsam/.venv with the pinned GTSAM
# wheel from PyPI (requirements.txt). Idempotent and quick once done; the harness runs it before
# the first GTSAM run of a sweep. Needs python3 with the venv module (Debian: python3-venv).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
venv=$here/.venv
stamp=$venv/.requirements
if [ -x "$venv/bin/python" ] && [ -f "$stamp" ] && cmp -s "$stamp" "$here/requirements.txt"; then
  exit 0
fi
command -v python3 >/dev/null || { echo "python3 not found: install Python 3 (Debian: python3 python3-venv)" >&2; exit 1; }
python3 -m venv "$venv" || { echo "python3 -m venv failed: install the venv module (Debian: python3-venv)" >&2; exit 1; }
"$venv/bin/pip" install --quiet --disable-pip-version-check -r "$here/requirements.txt"
cp "$here/requirements.txt" "$stamp"
