#!/usr/bin/env bash
# One-command set-up and run on a fresh machine (see README):
#   bash tools/run.sh main   -> install into .venv, then `rtctl sim` on the default scenario
#   bash tools/run.sh test   -> install into .venv (dev and sweep-dask extras), lint, run the
#                               test suite
set -euo pipefail
cd "$(dirname "$0")/.."
job="${1:-main}"
venv="${RTCTL_VENV:-.venv}"
python="${PYTHON:-python3}"

if [ ! -x "$venv/bin/python" ]; then
    echo "creating virtual environment $venv" >&2
    "$python" -m venv "$venv"
fi
# shellcheck disable=SC1091
. "$venv/bin/activate"
# the extras the test suite imports (tests/tools/test_clean_clone.py checks this list against
# the imports of rtctl, plant_sim, tests and tools)
extras="dev,sweep-dask"
if ! python -c "import rtctl, filterpy, can, cantools, mcap, mcap_protobuf, lz4, rerun, control, \
pytest, pytest_rerunfailures, xdist, can_remote, hypothesis, dask.distributed" 2>/dev/null \
   || [ pyproject.toml -nt "$venv/.installed" ] \
   || [ -n "$(find rtctl/runtime/anglecore -newer "$venv/.installed" 2>/dev/null)" ]; then
    echo "installing rtctl and its dependencies ($extras) into $venv" >&2
    python -m pip install -q --upgrade pip
    python -m pip install -q -e ".[$extras]"
    touch "$venv/.installed"
fi
# the compiled angle core is optional (no C compiler: the loop runs its Python twin); say so
python -c "import rtctl.runtime.compiled as c; c.UNAVAILABLE and print(c.UNAVAILABLE)" >&2
export RERUN_ANALYTICS=0
if command -v rerun >/dev/null 2>&1; then rerun analytics disable >/dev/null 2>&1 || true; fi

case "$job" in
    main)
        shift || true
        exec rtctl sim "$@"
        ;;
    test)
        shift || true
        mkdir -p logs                   # the default log folder (only logs/.gitkeep is tracked)
        ruff check .
        if [ "$#" -gt 0 ]; then exec python -m pytest -q "$@"; fi
        # the computation-only tests (marker `pure`, tests/conftest.py) on two workers, a
        # file to a worker; then every other test (wall clock, realtime processes) alone
        python -m pytest -q -p xdist -n 2 --dist loadfile -m pure
        exec python -m pytest -q -m "not pure"
        ;;
    *)
        echo "usage: bash tools/run.sh main|test [args...]" >&2
        exit 2
        ;;
esac
