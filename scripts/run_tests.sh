#!/usr/bin/env bash
# Set up everything and run the whole test suite: lint, engine tests (tests/, plain Python),
# Blender tests (blender_tests/, against the bpy module). Extra arguments go to both pytest runs.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup_env.sh all
CFR_CT_INV3="$(scripts/fetch_test_data.sh)"
export CFR_CT_INV3
# keep an installed copy of the extension from shadowing the checkout during tests
BLENDER_USER_RESOURCES="$(mktemp -d)"
export BLENDER_USER_RESOURCES
trap 'rm -rf "$BLENDER_USER_RESOURCES"' EXIT

.venv/bin/ruff check .

run_pytest() {  # pytest exits 5 when it collects nothing: that is a failure here too
  local py="$1"; shift
  set +e; "$py" -m pytest "$@"; local rc=$?; set -e
  if [ "$rc" = 5 ]; then echo "error: no tests ran in $*" >&2; return 1; fi
  return "$rc"
}
run_pytest .venv/bin/python tests "$@"
run_pytest .venv-blender/bin/python blender_tests -p no:cacheprovider "$@"
echo "all tests passed"
