"""Any substep count at any loop rate: 1500 Hz (a 666 667 ns period, a prime number of
nanoseconds) with the default 8 substeps was refused at load, so no user could run it."""

from __future__ import annotations

import numpy as np
import pytest

from plant_sim.params import truth_parameters
from plant_sim.plant import AmpCommand, TruthPlant
from rtctl.config import load_config
from rtctl.sim.run import simulate


@pytest.mark.parametrize("rate_hz, substeps", [(1500, 8), (2000, 7), (2500, 3)])
def test_node_times_are_whole_ns_within_the_period_and_the_physics_uses_h(rate_hz, substeps):
    cfg = load_config(None, [f"loop.rate_hz={rate_hz}", f"plant_sim.substeps={substeps}"])
    plant = TruthPlant(truth_parameters(cfg))
    offsets = plant.node_offsets_ns
    exact = np.arange(substeps) * 1e9 / rate_hz / substeps
    assert offsets[0] == 0 and np.all(np.diff(offsets) > 0) and offsets[-1] < plant.period_ns
    assert np.max(np.abs(offsets - exact)) < 1.0       # rounded down to whole ns
    assert plant.h_s == pytest.approx(plant.period_ns * 1e-9 / substeps, rel=1e-12)
    state = plant.rest_state(0)
    for k in range(5):       # a constant command: the tip rises and stays finite
        state, samples = plant.step(state, AmpCommand(1.0, True, k * plant.period_ns),
                                    k * plant.period_ns, 0)
    assert np.all(np.isfinite(samples.tip_m)) and plant.tip_m(state) > 0.0


def test_a_session_at_1500_hz_with_the_default_substeps_is_done(tmp_path):
    # 0.15 s: long enough for the default angle-synchronous (orbit) schedule
    cfg = load_config(None, ["reference.duration_s=0.15", "reference.ramp_s=0.02",
                             "loop.rate_hz=1500"])
    report = simulate(cfg, "nonlinear-lqg", tmp_path)
    assert report["final_state"] == "DONE", report
    assert report["truth_rms_error_m"] < 2e-6        # tracks (2 kHz default: 0.1 µm)
