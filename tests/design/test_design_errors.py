"""A model or weights without a stabilizing design is a DesignError naming the keys (exit 1
with one line), never an internal error: each of these raised LinAlgError or ValueError from
scipy inside the linear design before."""

from __future__ import annotations

import warnings

import pytest

from rtctl.config import load_config
from rtctl.design.nonlinear import DesignError
from rtctl.design.pipeline import design_schedule

#: Long enough for an angle-synchronous (orbit) schedule: ramp-in and one revolution at the
#: bottom of the speed band (~0.041 s here) before the ramp-out at duration_s - ramp_s.
SHORT = ["reference.duration_s=0.15", "reference.ramp_s=0.02"]


@pytest.mark.parametrize("sync", ["angle", "time"])    # both designs: orbit and time
@pytest.mark.parametrize("item, words", [
    ("design.Q=1e300", ["design.Q = 1e+300", "no stabilizing design"]),
    ("design.R=1e-300", ["design.R = 1e-300", "no stabilizing design"]),
    ("plant.kL=1e300", ["plant.kL = 1e+300", "not finite"]),
])
def test_no_stabilizing_design_is_a_design_error_naming_the_keys(item, words, sync):
    cfg = load_config(None, [*SHORT, item, f'reference.sync="{sync}"'])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)      # overflow on the way there
        with pytest.raises(DesignError) as e:
            design_schedule(cfg)
    for w in words:
        assert w in str(e.value)
