"""The LATENCY fault: the supervisor refuses a loop whose estimated latency error (already
reduced by 3σ by the controller) leaves design.delay_uncertainty_s + latency_fault_margin_s."""

from __future__ import annotations

import pytest

from rtctl.config import load_config
from rtctl.recording.record import LoopState
from rtctl.runtime.safety import CycleInputs, Fault, Supervisor


def _inputs(err_s: float) -> CycleInputs:
    return CycleInputs(t_ns=1, cycles_since_sensor=0, amp_age_ns=0, latency_error_s=err_s)


@pytest.mark.parametrize("band_s, err_s, faults", [
    (0.0, 39e-6, False), (0.0, 41e-6, True), (0.0, -41e-6, True),
    (50e-6, 85e-6, False), (50e-6, -91e-6, True),
])
def test_latency_error_beyond_band_plus_margin_faults(band_s, err_s, faults):
    cfg = load_config(None, [])
    assert cfg.safety.latency_fault_margin_s == pytest.approx(40e-6)
    sup = Supervisor(cfg.safety, latency_band_s=band_s)
    sup.state = LoopState.RUNNING
    out = sup.supervise(_inputs(err_s))
    assert bool(sup.faults & Fault.LATENCY) is faults
    if faults:
        assert out[-1].to_state == LoopState.FAULT and out[-1].cause == "latency"
