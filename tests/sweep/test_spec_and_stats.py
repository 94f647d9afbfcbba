"""Sweep ranges, seeded draws, validation (exit 78) and the error statistics."""

import numpy as np
import pytest

from rtctl.cli import main
from rtctl.config import ConfigError
from rtctl.sweep.spec import (
    VaryRange,
    draw,
    parse_vary,
    resolve_ranges,
    sample_sets,
    validate_samples,
)
from rtctl.sweep.stats import summarize


def test_parse_vary_accepts_a_range_and_rejects_bad_ones():
    assert parse_vary("plant_sim.mismatch.kL=0.9:1.1") == VaryRange("plant_sim.mismatch.kL",
                                                                     0.9, 1.1)
    for bad, why in [("plant_sim.mismatch.kL=1.1:0.9", "above"),
                     ("plant_sim.mismatch.kL=a:1", "numbers"),
                     ("plant_sim.mismatch.kL=0.9", "key=lo:hi"),
                     ("plant_sim.mismatch.kL=0.9:1:2", "key=lo:hi"),
                     ("plant_sim.mismatch.kL=nan:1", "finite")]:
        with pytest.raises(ConfigError, match=why):
            parse_vary(bad)


def test_resolve_checks_keys_and_marks_integer_keys_and_nominal_values():
    rs = resolve_ranges(None, [], [parse_vary("plant_sim.mismatch.kL=0.9:1.1"),
                                   parse_vary("reference.lobes=2:4"),
                                   parse_vary("plant_sim.sensor_noise_m=0:1e-6")])
    assert [(r.integer, r.nominal) for r in rs] == [(False, 1.0), (True, 2.0), (False, 0.0)]
    for bad, why in [("plant_sim.mismatch.nope=0.9:1.1", "unknown key"),
                     ("reference.kind=0:1", "not a numeric key"),
                     ("reference.lobes=1.5:3", "integer key"),
                     ("plant.kL=-1:1", "must be > 0"),
                     ("nosection.x=0:1", "unknown section")]:
        with pytest.raises(ConfigError, match=why):
            resolve_ranges(None, [], [parse_vary(bad)])
    with pytest.raises(ConfigError, match="more than once"):
        resolve_ranges(None, [], [parse_vary("plant.kL=1e7:2e7")] * 2)


def test_draws_are_seeded_uniform_and_inside_the_ranges():
    rs = resolve_ranges(None, [], [parse_vary("plant_sim.mismatch.kL=0.9:1.1"),
                                   parse_vary("reference.lobes=2:4")])
    a, b, c = draw(rs, 200, 7), draw(rs, 200, 7), draw(rs, 200, 8)
    assert a == b and a != c
    kl = np.array([d["plant_sim.mismatch.kL"] for d in a])
    lobes = {d["reference.lobes"] for d in a}
    assert kl.min() >= 0.9 and kl.max() <= 1.1 and kl.std() > 0.04   # uniform: std 0.058
    assert lobes == {2, 3, 4} and all(isinstance(v, int) for v in lobes)
    assert sample_sets(rs, a[0])[1] == f"reference.lobes={a[0]['reference.lobes']}"


def test_every_drawn_configuration_is_validated():
    rs = [VaryRange("plant_sim.mismatch.kL", 0.9, 1.1)]
    validate_samples(None, [], rs, [{"plant_sim.mismatch.kL": 1.0}])
    with pytest.raises(ConfigError, match="sweep sample 1"):
        validate_samples(None, [], rs, [{"plant_sim.mismatch.kL": 1.0},
                                        {"plant_sim.mismatch.kL": -1.0}])


@pytest.mark.parametrize("vary, words", [
    ("plant_sim.mismatch.nope=0.9:1.1", "unknown key"),
    ("plant_sim.mismatch.kL=1.1:0.9", "above"),
    ("plant_sim.mismatch.kL=x:y", "numbers"),
])
def test_cli_invalid_vary_exits_78_before_any_session(tmp_path, capsys, vary, words):
    rc = main(["sweep", "--vary", vary, "--samples", "2", "--log", str(tmp_path)])
    assert rc == 78
    assert words in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def _row(i, params, rms, state="DONE"):
    return {"index": i, "params": params, "status": "ran", "truth_rms_error_m": rms,
            "truth_max_error_m": 3 * rms, "final_state": state}


def test_summary_distribution_and_drivers():
    rng = np.random.default_rng(0)
    rows = []
    for i in range(40):
        a, b, c = rng.uniform(0.9, 1.1, 3)
        # error grows with |a - 1| (a V), linearly with b, not at all with c
        rows.append(_row(i, {"a": a, "b": b, "c": c}, 1e-6 * (20 * abs(a - 1) + 10 * (b - 0.9))
                         + 1e-9 * rng.standard_normal(), "FAULT" if i == 5 else "DONE"))
    rows.append({"index": 40, "params": {"a": 1.0, "b": 1.0, "c": 1.0}, "status": "refused",
                 "reason": "limit"})
    ranges = [VaryRange(k, 0.9, 1.1, False, 1.0) for k in "abc"]
    s = summarize(rows, ranges)
    rms = np.array([r["truth_rms_error_m"] for r in rows[:40]])
    assert s["ran"] == 40 and s["refused"] == [40] and s["faulted"] == [5]
    assert s["rms"]["median_m"] == pytest.approx(np.median(rms))
    assert s["rms"]["p95_m"] == pytest.approx(np.percentile(rms, 95))
    assert s["rms"]["worst_index"] == int(np.argmax(rms))
    assert s["max"]["worst_m"] == pytest.approx(3 * rms.max())
    d = {x["key"]: x for x in s["drivers"]}
    assert [x["key"] for x in s["drivers"]][-1] == "c"
    assert d["a"]["spearman_rho_deviation"] > max(0.45, abs(d["a"]["spearman_rho"]))
    assert d["b"]["spearman_rho"] > 0.5 and abs(d["c"]["spearman_rho"]) < 0.35
    assert d["b"]["effect_over_range_m"] == pytest.approx(10e-6 * 0.2, rel=0.3)
