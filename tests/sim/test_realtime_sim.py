"""`rtctl sim --realtime`: two processes on the bus this machine has, and the report says which
(vcan0 where SocketCAN exists; here, without AF_CAN, udp_multicast in a private network
namespace; python-can-remote on 127.0.0.1 when no namespace can be made)."""

import json

import pytest

from rtctl.cli import main
from rtctl.sim import realtime
from rtctl.sim.netns import NetnsUnavailable, open_private_netns
from tests.reliability.realtime import JITTER_FAULTS

pytestmark = pytest.mark.realtime

#: The bus kinds a report may name (an explicit --interface is "explicit").
KINDS = ("vcan0", "udp_multicast-netns", "remote-websocket")


def expected_kind() -> str:
    """The bus the automatic choice must take on this machine, probed independently."""
    if realtime.socketcan_available("vcan0"):
        return "vcan0"
    try:
        open_private_netns().close()
    except NetnsUnavailable:
        return "remote-websocket"
    return "udp_multicast-netns"


def run_sim(tmp_path, capsys, duration_s: float, sets: tuple[str, ...] = ()) -> dict:
    args = ["sim", "--realtime", "--json", "--quiet", "--log", str(tmp_path),
            "--duration", str(duration_s), *[a for s in sets for a in ("--set", s)]]
    rc = main(args)
    out = capsys.readouterr()
    assert rc == 0, out.err[-2000:]          # it ran; a FAULT is its report's final state
    r = json.loads(out.out)
    assert (r["final_state"] == "DONE") == ("not DONE" not in out.err)    # and said so
    return r


def check_outcome(r: dict, tmp_path, duration_s: float) -> str:
    """The asserts every realtime session shares, then the outcome's own: the schedule ran
    to its end, or a fault that the machine's timing explains."""
    assert r["mode"] == "realtime" and r["bus"]["kind"] in KINDS
    ran = any(t["to"] == "RUNNING" for t in r["transitions"])
    assert r["limit_violations"] == 0
    # tracking judged while the part is cut: by angle it begins at the first index after
    # START, so a session that faults before it has no judged record
    assert ran or r["truth_rms_error_m"] is None
    assert r["final_state"] != "DONE" or r["truth_rms_error_m"] is not None
    assert r["missing_cycles"] == 0 and r["dropped_records"] == 0
    assert r["overruns"] >= 0                      # counted, never asserted to be zero
    emu = r["emulator"]                            # plant-sim serve's own account
    assert emu["cycles"] > 0 and emu["missed"] >= 0 and emu["commands"] > 0, emu
    if r["final_state"] == "DONE":
        assert not r["faults"], r["faults"]
        assert r["cycles"] > duration_s * r["rate_hz"]      # the whole schedule
        assert {"from": "RUNNING", "to": "DONE", "cause": "schedule complete"} in [
            {k: t[k] for k in ("from", "to", "cause")} for t in r["transitions"]]
    else:
        assert r["final_state"] == "FAULT" and r["faults"], r
        for fault in r["faults"]:
            assert fault["code"] and not fault["code"] & ~int(JITTER_FAULTS), fault
    folder = tmp_path / r["log_dir"].split("/")[-1]
    assert (folder / "controller.mcap").is_file() and (folder / "truth.mcap").is_file()
    assert (folder / "report.png").is_file()
    assert json.loads((folder / "report.json").read_text())["bus"] == r["bus"]
    print(f"realtime sim on {r['bus']['kind']}: {r['final_state']}, {r['cycles']} cycles, "
          f"{r['overruns']} overruns, {r['faults']}")
    return r["final_state"]


def test_default_2khz_session_runs_on_the_automatic_bus(tmp_path, capsys):
    """The default configuration (2 kHz) for 1 s, as a user types it."""
    kind = expected_kind()
    if kind == "remote-websocket":
        pytest.importorskip("can_remote", reason="no namespace and no python-can-remote")
    r = run_sim(tmp_path, capsys, 1.0)
    assert r["bus"]["kind"] == kind, r["bus"]
    check_outcome(r, tmp_path, 1.0)
    if kind == "udp_multicast-netns":
        assert r["bus"]["interface"] == "udp_multicast" and r["bus"]["channel"] == "239.255.82.84"
        assert r["bus"]["ttl"] == 0 and r["bus"]["namespace"]
        assert set(r["bus"]["passed_over"]) == {"vcan0"}


def test_websocket_fallback_when_no_namespace_can_be_made(tmp_path, capsys, monkeypatch):
    """unshare refused (simulated): the session runs over python-can-remote on 127.0.0.1 and
    the report says why the namespace bus was passed over."""
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    if realtime.socketcan_available("vcan0"):
        pytest.skip("vcan0 exists here: the automatic choice never reaches the fallback")

    def refused(timeout_s: float = 10.0):
        raise NetnsUnavailable("`unshare --net` did not give a private namespace: refused "
                               "(simulated by the test)")

    monkeypatch.setattr(realtime, "open_private_netns", refused)
    monkeypatch.setattr(realtime.guard, "current_namespace_problem", lambda: "not private")
    r = run_sim(tmp_path, capsys, 0.4, ("loop.rate_hz=500", "reference.rpm=600",
                                         "plant_sim.hysteresis_points=32",
                                         "design.delay_s=0.002",
                                         "safety.innovation_limit_m=1e-4"))
    assert r["bus"]["kind"] == "remote-websocket", r["bus"]
    assert r["bus"]["channel"].startswith("ws://127.0.0.1:")
    assert "simulated by the test" in r["bus"]["passed_over"]["udp_multicast-netns"]
    check_outcome(r, tmp_path, 0.4)


def test_realtime_scenario_session_tracks_when_it_runs_through(tmp_path, capsys):
    """`--scenario realtime` (sync, CAN FD look-ahead, FIFO, the independent truth) for 1 s:
    DONE at the issue's realtime goal (0.5 µm RMS against the emulator's truth), or a fault
    that the machine's timing explains."""
    kind = expected_kind()
    if kind == "remote-websocket":
        pytest.skip("the realtime scenario's timing needs the namespace's bus (or vcan0)")
    r = run_sim(tmp_path, capsys, 1.0, ('plant_sim.scenario="realtime"',))
    assert r["scenario"] == "realtime" and r["emulator"]["syncs"] > 0
    if check_outcome(r, tmp_path, 1.0) == "DONE":
        assert r["truth_rms_error_m"] <= 0.5e-6, r["truth_rms_error_m"]
