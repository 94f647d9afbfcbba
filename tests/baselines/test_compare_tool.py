"""tools/compare_baselines.py on a quick subset: tables, ratios, relaxed reruns, refusals."""

import importlib.util
import json
from pathlib import Path

import pytest

from rtctl.baselines.compare import CONTROLLERS, run_one

pytest.importorskip("control")

TOOL = Path(__file__).resolve().parents[2] / "tools" / "compare_baselines.py"


@pytest.fixture(scope="module")
def tool():
    spec = importlib.util.spec_from_file_location("compare_baselines", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quick_run_writes_tables_and_honest_ratios(tool, tmp_path, capsys):
    md, js = tmp_path / "cmp.md", tmp_path / "cmp.json"
    rc = tool.main(["--quick", "--scenarios", "machining", "--controllers",
                    "rtctl,paper-open,pc-linear-lqg", "--out", str(md), "--json", str(js),
                    "--workers", "1",
                    "--log", str(tmp_path / "logs")])
    assert rc == 0
    text = md.read_text()
    assert "### machining" in text and "python-control" in text and "CPUs" in text
    assert capsys.readouterr().out.strip() == text.strip()
    doc = json.loads(js.read_text())
    rows = {r["controller"]: r for r in doc["results"][0]["rows"]}
    assert rows["rtctl"]["rms_ratio"] == 1.0 and rows["rtctl"]["final_state"] == "DONE"
    # The quadratic coupling is not small: the Eq. 28 and linear designs are far off.
    assert rows["paper-open"]["rms_ratio"] > 10 and rows["pc-linear-lqg"]["rms_ratio"] > 10
    for r in rows.values():
        if r["final_state"] == "FAULT":
            assert r["relaxed"]["final_state"] == "DONE"
            assert r["full_rms_error_m"] == r["relaxed"]["truth_rms_error_m"]
            assert "FAULT" in text


def test_a_design_over_the_current_limit_is_reported_as_refused(tool, tmp_path):
    sets = ("reference.duration_s=0.1", "reference.ramp_s=0.02", "actuator.current_limit_A=1.0")
    row = run_one(sets, CONTROLLERS[0], tmp_path, {})
    assert row["status"] == "refused" and "current_limit_A" in row["reason"]
    lines = tool.scenario_table("limited", "", [row])
    assert any("refused: " in line for line in lines)


def test_unknown_scenario_is_refused(tool, capsys):
    with pytest.raises(SystemExit):
        tool.main(["--scenarios", "nope"])
    assert "unknown scenario nope" in capsys.readouterr().err
