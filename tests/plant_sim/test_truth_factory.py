"""plant_sim.truth_factory: one place picks the truth; both truths offer the node's interface."""

from __future__ import annotations

import numpy as np
import pytest

from plant_sim.amplifier import FAULT_BITS
from plant_sim.params import truth_parameters
from plant_sim.physics.truth import IndependentTruth
from plant_sim.plant import AmpCommand, TruthPlant
from plant_sim.truth_factory import make_truth
from plant_sim.truthlog import truth_layout
from rtctl.config import ConfigError, load_config

SHORT = ("reference.duration_s=0.06", "reference.ramp_s=0.02")


def _cfg(*sets: str):
    return load_config(None, [*SHORT, *sets])


def test_the_default_truth_is_the_independent_one_in_the_papers_state():
    plant = make_truth(_cfg())
    assert isinstance(plant, IndependentTruth) and plant.initial_state == "paper"
    meta = truth_layout(plant).meta
    assert meta["truth"] == "independent" and meta["initial_state"] == "paper"
    assert "hysteresis_points" not in meta and int(meta["hysterons"]) > 0


@pytest.mark.parametrize("state", ["paper", "demagnetized", "saturated"])
def test_the_design_model_truth_takes_the_initial_state_and_starts_at_rest(state):
    plant = make_truth(_cfg("plant_sim.truth=design-model", f"plant_sim.initial_state={state}",
                            "plant_sim.hysteresis_points=32"))
    assert isinstance(plant, TruthPlant)
    meta = truth_layout(plant).meta
    assert meta["truth"] == "design-model" and meta["initial_state"] == state
    st, samples = plant.step(plant.rest_state(0), AmpCommand(0.0, True, 0), 0)
    assert np.all(samples.force_N == 0.0) and np.all(samples.tip_m == 0.0)


def test_the_design_model_truth_built_directly_is_unchanged_demagnetized():
    """TruthPlant(params) keeps its demagnetized start, bit for bit."""
    params = truth_parameters(_cfg("plant_sim.hysteresis_points=32"))
    a, b = TruthPlant(params), TruthPlant(params, initial_state="demagnetized")
    sa, sb = a.rest_state(0), b.rest_state(0)
    for k in range(20):
        cmd = AmpCommand(1.0 + 0.5 * np.sin(k), True, sa.t_ns)
        sa, xa = a.step(sa, cmd, sa.t_ns)
        sb, xb = b.step(sb, cmd, sb.t_ns)
        assert all(np.array_equal(u, v) for u, v in zip(xa, xb, strict=True))


def test_an_initial_state_only_the_independent_truth_has_is_a_config_error():
    cfg = _cfg("plant_sim.truth=design-model", "plant_sim.initial_state=random")
    with pytest.raises(ConfigError, match="plant_sim.initial_state"):
        make_truth(cfg)


@pytest.mark.parametrize("kind", ["amp_stuck", "amp_gain"])
def test_both_truths_play_the_injected_amplifier_faults_alike(kind):
    """The amplifier's setpoint under amp_stuck / amp_gain is the same in both truths."""
    targets = []
    for truth in ("independent", "design-model"):
        plant = make_truth(_cfg(f"plant_sim.truth={truth}", "plant_sim.hysteresis_points=32"))
        st = plant.rest_state(0)
        st, _ = plant.step(st, AmpCommand(0.4, True, 0), 0)
        st, s = plant.step(st, AmpCommand(1.2, True, st.t_ns), st.t_ns, FAULT_BITS[kind])
        targets.append((st.ramp_end_A, s.current_cmd_A.copy()))
    assert targets[0][0] == pytest.approx(targets[1][0])
    assert targets[0][0] == pytest.approx(0.4 if kind == "amp_stuck" else 0.6)
    np.testing.assert_allclose(targets[0][1], targets[1][1], rtol=1e-12)
