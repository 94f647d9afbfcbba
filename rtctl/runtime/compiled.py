"""The compiled angle core (C, `rtctl/runtime/anglecore/`), when this install has it.

The angle-synchronous cycle's tracker, row lookup and per-revolution learner each have a
Python reference (the specification, and the fallback) and a compiled twin that gives the same
floats bit for bit (tests/runtime/test_compiled_core.py). `pip install` builds the twin when a C
compiler is there (pyproject.toml: an optional extension); without one the loop runs the
Python, and `rtctl sim` and `rtctl run` say so. On these machines the Python's angle path adds
~6–18 µs to a warm cycle, the compiled one 0–3 µs (BENCHMARKS.md, "The compiled angle core").
"""

from __future__ import annotations

#: The C interface this Python is written against (ANGLECORE_INTERFACE in anglecore.h).
INTERFACE = 2

try:
    from rtctl.runtime import _anglecore as core
    UNAVAILABLE = ""
except ImportError as exc:          # not built (no C compiler at install), or another Python's
    core = None
    UNAVAILABLE = (f"the compiled angle core is not built ({exc}): the angle path runs in "
                   f"Python (~6–18 µs a cycle more); install a C compiler and reinstall "
                   f"(`pip install -e .`) to build it")
if core is not None and getattr(core, "INTERFACE", None) != INTERFACE:
    UNAVAILABLE = (f"the compiled angle core is a stale build (interface "
                   f"{getattr(core, 'INTERFACE', 'unknown')}, this code needs {INTERFACE}): the "
                   f"angle path runs in Python; reinstall (`pip install -e .`) to rebuild it")
    core = None


def use_compiled(requested: bool) -> bool:
    """True if the compiled core is requested and built."""
    return bool(requested) and core is not None
