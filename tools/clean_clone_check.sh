#!/usr/bin/env bash
# The README's promise, checked in full: clone HEAD into a temporary folder (no .venv, no
# logs/.cache, no pytest or ruff cache, nothing untracked) and run the README's test command
# there. It creates its own virtual environment, so pip fetches the dependencies.
#   bash tools/clean_clone_check.sh            # then remove the clone
#   KEEP=1 bash tools/clean_clone_check.sh     # keep it (the path is printed)
# Extra arguments go to pytest, e.g. `-m "not realtime"`.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
tmp="$(mktemp -d "${TMPDIR:-/tmp}/rtctl-clean-clone.XXXXXX")"
cleanup() { if [ -z "${KEEP:-}" ]; then rm -rf "$tmp"; else echo "clone kept in $tmp" >&2; fi; }
trap cleanup EXIT
git clone -q --no-local --no-hardlinks "$root" "$tmp/rtctl"
cd "$tmp/rtctl"
echo "clean clone of $(git rev-parse --short HEAD) in $tmp/rtctl" >&2
status=0
bash tools/run.sh test "$@" || status=$?
cpu="$(grep -m1 'model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2 | sed 's/^ *//')"
echo "clean clone: exit $status on ${cpu:-unknown CPU} ($(nproc) cores), $(.venv/bin/python -V 2>&1)" >&2
exit "$status"
