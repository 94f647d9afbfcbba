"""Without a usable compiled angle core the product runs its Python twin and says why: a
missing build (no C compiler at install) and a stale one (an editable install keeps its old
build after a pull) alike. Run in a fresh interpreter: the choice is made at import."""

from __future__ import annotations

import subprocess
import sys

import pytest

PROBE = """
import sys, types
{fake}
import rtctl.runtime.compiled as c
from rtctl.runtime import angle_playback, learner
print(c.core, c.UNAVAILABLE, angle_playback.AnglePlaybackC, learner.AngleLearnerC,
      c.use_compiled(True), sep=" | ")
"""


@pytest.mark.parametrize("fake, says", [
    # a build of another interface
    ("m = types.ModuleType('rtctl.runtime._anglecore'); m.INTERFACE = 0\n"
     "sys.modules['rtctl.runtime._anglecore'] = m", "stale build (interface 0"),
    # no build at all: the import fails
    ("sys.modules['rtctl.runtime._anglecore'] = None", "not built"),
])
def test_no_usable_core_means_the_python_twin_and_a_reason(fake, says):
    out = subprocess.run([sys.executable, "-c", PROBE.format(fake=fake)], capture_output=True,
                         text=True, check=True).stdout.strip()
    core, reason, playback_c, learner_c, used = (s.strip() for s in out.split(" | "))
    assert says in reason and "reinstall" in reason
    assert (core, playback_c, learner_c, used) == ("None", "None", "None", "False")
