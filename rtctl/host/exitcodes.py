"""Exit codes of `rtctl` and `plant-sim`, in one place.

The sysexits codes are the operating system's (`os.EX_*`, BSD sysexits.h); the project adds
`EX_FAIL` (a job that ran and did not succeed, e.g. a design that did not converge), `EX_LOSSY`
(`rtctl log recover` saved the file but lost records) and `EX_INTERRUPTED` (SIGINT, 128 + 2).
argparse's own usage errors exit 2.
"""

from __future__ import annotations

import os


def _sysexit(name: str, value: int) -> int:
    """`os.<name>` (absent on Windows: the sysexits value then)."""
    return int(getattr(os, name, value))


EX_OK = _sysexit("EX_OK", 0)
EX_USAGE = _sysexit("EX_USAGE", 64)               # a bad command-line value
EX_DATAERR = _sysexit("EX_DATAERR", 65)           # bad input data (schedule, table, log)
EX_NOINPUT = _sysexit("EX_NOINPUT", 66)           # an input file is missing
EX_UNAVAILABLE = _sysexit("EX_UNAVAILABLE", 69)   # a bus or service is unavailable
EX_SOFTWARE = _sysexit("EX_SOFTWARE", 70)         # internal error (a bug: please report it)
EX_CANTCREAT = _sysexit("EX_CANTCREAT", 73)       # an output cannot be created
EX_IOERR = _sysexit("EX_IOERR", 74)               # an output is incomplete
EX_CONFIG = _sysexit("EX_CONFIG", 78)             # bad configuration

EX_FAIL = 1
EX_LOSSY = 3
EX_INTERRUPTED = 130
