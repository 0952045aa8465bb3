#!/usr/bin/env bash
# Set up everything and run the main job on the built-in demo data.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup_env.sh blender
exec .venv-blender/bin/python scripts/cfr.py demo --out out/demo --json out/demo/result.json "$@"
