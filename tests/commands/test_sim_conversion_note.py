"""`rtctl sim` says when the emulated sensor's latency (a conversion time: the encoder is latched
at the sample's stamp) is left out of can.sensor_conversion_s while the part plays by angle, and
when the design's amplifier hold is not the emulated amplifier's."""

from __future__ import annotations

import math

import pytest

from rtctl.commands.sim_cmd import conversion_note, hold_note
from rtctl.config import load_config


@pytest.mark.parametrize("rpm", [600.0, 3000.0])
def test_an_undeclared_conversion_time_is_named_with_its_angle_error(rpm):
    cfg = load_config(None, ["plant_sim.sensor_latency_s=150e-6", f"reference.rpm={rpm}"])
    note = conversion_note(cfg)
    assert "can.sensor_conversion_s = 0.00015" in note and "150 us" in note
    assert f"{150e-6 * 2 * math.pi * rpm / 60 * 1e3:.1f} mrad" in note


@pytest.mark.parametrize("sets", [
    ["plant_sim.sensor_latency_s=150e-6", "can.sensor_conversion_s=150e-6"],
    ["plant_sim.sensor_latency_s=150e-6", 'reference.sync="time"'],
    ["plant_sim.sensor_latency_s=150e-6", 'reference.kind="paper"'],
    [],
])
def test_nothing_to_say_when_declared_played_by_time_or_without_latency(sets):
    assert conversion_note(load_config(None, sets)) == ""


def test_a_hold_the_emulated_amplifier_does_not_have_is_named():
    note = hold_note(load_config(None, ['actuator.hold="zero"']))
    assert 'actuator.hold = "zero"' in note and 'plant_sim.amplifier_hold = "linear"' in note
    both = ['actuator.hold="zero"', 'plant_sim.amplifier_hold="zero"']
    assert hold_note(load_config(None, both)) == "" and hold_note(load_config(None, [])) == ""
