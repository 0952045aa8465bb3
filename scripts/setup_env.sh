#!/usr/bin/env bash
# Create (or update) the project's virtual environments from the pinned requirement files.
#   scripts/setup_env.sh dev       -> .venv          engine, tests, benchmarks (numpy 2)
#   scripts/setup_env.sh blender   -> .venv-blender  Blender as a module (bpy 5.0.1, numpy 1.26)
#   scripts/setup_env.sh all       -> both
# Needs only Python 3.11 with venv and pip, and access to PyPI. Re-running is cheap: a venv is
# rebuilt only when its requirement file changed.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

pick_python() {
  for py in "${CFR_PYTHON:-}" python3.11 python3 python; do
    [ -n "$py" ] || continue
    if command -v "$py" >/dev/null 2>&1 &&
       "$py" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
      echo "$py"; return 0
    fi
  done
  echo "error: Python 3.11 is needed (Blender 4.2-5.0 embed 3.11); install it or set CFR_PYTHON." >&2
  return 1
}

make_venv() {  # $1 = venv dir, $2 = requirements file
  local dir="$1" req="$2" stamp want
  want="$(sha256sum "$req" | cut -d' ' -f1)"
  stamp="$dir/.cfr-requirements.sha256"
  if [ -x "$dir/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    return 0
  fi
  local py; py="$(pick_python)"
  echo "setting up $dir from $req ..." >&2
  rm -rf "$dir"
  "$py" -m venv "$dir"
  "$dir/bin/python" -m pip install --quiet --disable-pip-version-check --no-input -r "$req"
  echo "$want" > "$stamp"
}

case "${1:-all}" in
  dev) make_venv .venv requirements/dev.txt ;;
  blender) make_venv .venv-blender requirements/blender.txt ;;
  all) make_venv .venv requirements/dev.txt; make_venv .venv-blender requirements/blender.txt ;;
  *) echo "usage: $0 [dev|blender|all]" >&2; exit 2 ;;
esac
