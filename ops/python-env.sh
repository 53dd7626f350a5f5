#!/usr/bin/env bash
# Creates (or reuses) the project's Python venv at .venv with the interop test dependencies:
# ROBOTIS's official SDK (the real peer of dxl-sim) and pytest. Idempotent.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/.venv"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$root/tests/interop/requirements.txt"
echo "$venv/bin/python"
