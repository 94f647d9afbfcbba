"""The electronics delay plant_sim.latency_s off the substep grid (both truths): the coil sees
the amplifier's piecewise-linear current at t − latency exactly, not rounded to Δt/m (130 µs
acted as 125 µs at 2 kHz × 8 substeps before, so a design for the configured value was
wrong by the rounding)."""

from __future__ import annotations

import numpy as np
import pytest

from plant_sim.params import truth_parameters
from plant_sim.physics import independent_truth
from plant_sim.physics.truth import AmpCommand as IndependentCommand
from plant_sim.plant import AmpCommand, TruthPlant

from .conftest import short_config

LATENCY_S = 130e-6            # 2.08 substeps of 62.5 µs


def _plant(kind: str, *sets: str):
    cfg = short_config("plant_sim.hysteresis_points=16", *sets)
    if kind == "design-model":
        return TruthPlant(truth_parameters(cfg)), AmpCommand
    return independent_truth(cfg, log2_hysterons=10), IndependentCommand


def _nodes(plant, make_cmd, currents) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Node times (s), amplifier output current and coil current H/n at every node."""
    st, t, cur, coil = plant.rest_state(), [], [], []
    turns = plant.params.turns_per_m
    for i in currents:
        t0 = st.t_ns
        st, s = plant.step(st, make_cmd(i, True, t0), t0)
        t.append((t0 + plant.node_offsets_ns) * 1e-9)
        cur.append(s.current_A)
        coil.append(s.field_A_per_m / turns)
    return np.concatenate(t), np.concatenate(cur), np.concatenate(coil)


@pytest.mark.parametrize("kind", ["design-model", "independent"])
def test_a_ramp_delayed_off_the_grid_is_the_current_at_t_minus_the_latency(kind):
    plant, make_cmd = _plant(kind, f"plant_sim.latency_s={LATENCY_S!r}")
    assert plant.delay_fraction == pytest.approx(0.08)
    assert plant.latency_s == pytest.approx(LATENCY_S, rel=1e-12)
    t, cur, coil = _nodes(plant, make_cmd, [0.0, 1.0, 2.5, -0.5, 0.3, 0.3])
    expected = np.interp(t - LATENCY_S, t, cur, left=0.0)    # cur: continuous (linear hold)
    np.testing.assert_allclose(coil, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", ["design-model", "independent"])
def test_a_step_delayed_off_the_grid_appears_at_t_plus_the_latency(kind):
    """Zero hold: 1 A commanded at t_0 is the setpoint from t_1 (the next period boundary) and
    reaches the coil at t_1 + latency —
    zero at every node before it, the full current at every node after it (no rounding
    to 125 µs, which would put the node at t_1 + 125 µs on the full current)."""
    plant, make_cmd = _plant(kind, f"plant_sim.latency_s={LATENCY_S!r}",
                             "plant_sim.amplifier_hold=zero")
    t, _, coil = _nodes(plant, make_cmd, [1.0, 1.0, 1.0])
    t_step = plant.period_ns * 1e-9 + LATENCY_S
    assert np.all(coil[t < t_step] == 0.0)
    np.testing.assert_allclose(coil[t > t_step], 1.0, rtol=0, atol=1e-12)
    assert np.any((t > t_step - 2 * plant.h_s) & (t < t_step))    # a node just before


@pytest.mark.parametrize("kind", ["design-model", "independent"])
def test_a_latency_on_the_grid_keeps_the_whole_substep_delay_line(kind):
    plant, _ = _plant(kind, f"plant_sim.latency_s={3 * 62.5e-6!r}")
    assert (plant.delay_substeps, plant.delay_fraction) == (3, 0.0)
    assert plant.rest_state().delay_line.shape[0] == 3
