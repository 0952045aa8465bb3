#!/usr/bin/env bash
# Fetch the real head CT used by the tests (Debian package invesalius-examples, GPL-2) into
# .cache/invesalius/ without installing anything system-wide. Prints the .inv3 path.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dest="$root/.cache/invesalius"
inv3="$dest/usr/share/doc/invesalius-examples/examples/Cranium.inv3"
installed=/usr/share/doc/invesalius-examples/examples/Cranium.inv3
if [ -f "$installed" ]; then echo "$installed"; exit 0; fi
if [ -f "$inv3" ]; then echo "$inv3"; exit 0; fi
mkdir -p "$dest"
cd "$dest"
if ! apt-get download invesalius-examples >/dev/null 2>&1; then
  # package lists may be empty on a fresh machine
  if [ "$(id -u)" = 0 ]; then apt-get update -qq >/dev/null; else sudo apt-get update -qq >/dev/null; fi
  apt-get download invesalius-examples >/dev/null
fi
dpkg-deb -x invesalius-examples_*.deb "$dest"
rm -f invesalius-examples_*.deb
[ -f "$inv3" ] || { echo "error: Cranium.inv3 not found in the package" >&2; exit 1; }
echo "$inv3"
