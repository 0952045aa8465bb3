#!/usr/bin/env bash
# Set up everything and run the main job: the demo on the built-in SYNTHETIC cohort (write the
# cohort, train a model, reconstruct held-out skulls, evaluate them against their true faces;
# .blend files, renders, report.html). Re-running resumes: finished steps are reused. Extra
# arguments go to `cfr.py demo` (see `.venv-blender/bin/python scripts/cfr.py demo --help`),
# e.g. --subjects 120 --resolution 1.9 --jobs 2, or --overwrite to start again.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup_env.sh blender
exec .venv-blender/bin/python scripts/cfr.py demo --out out/demo --resume \
  --json out/demo/result.json "$@"
