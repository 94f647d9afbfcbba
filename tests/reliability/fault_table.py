"""The fault matrix: one table drives the tests (`test_fault_matrix.py`) and the document
(`docs/fault_matrix.md`, the part between the markers is `render_markdown()`).

Each row is one injected fault: where it comes from (an emulator fault kind of
`plant_sim.faults`, or a controller-side injection the lockstep driver makes), how long it
lasts, and the expected outcome when it is injected while the loop is ARMED and while it is
RUNNING: a FAULT carrying the given `Fault` bit within the row's detection bound, or
"absorbed" (no fault; the frames the fault spoils are counted as rejected by kind; tracking
continues). Times are on the lockstep clock at the default 2 kHz.

Regenerate the document's table after editing a row:

    python -m tests.reliability.fault_table --write
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rtctl.config import Config
from rtctl.runtime.safety import Fault

DOC = Path(__file__).resolve().parents[2] / "docs" / "fault_matrix.md"
BEGIN, END = "<!-- fault-matrix:begin -->", "<!-- fault-matrix:end -->"

T_ARMED_S = 0.02        # injection time while ARMED (the loop arms at the first cycle)
START_S = 0.01          # start request of the RUNNING phase
T_RUNNING_S = 0.08      # injection time while RUNNING (inside the periodic part)
BASE_SETS = ("reference.duration_s=0.2", "reference.ramp_s=0.03")
LATENCY_STEP_S = 200e-6     # the latency-step row's step of the sensor latency


@dataclass(frozen=True)
class Outcome:
    """Expected result of one injection.

    fault:    the Fault bit the FAULT transition must carry; 0 = absorbed (no fault).
    rejected: (kinds, per_period): the loop's decoder counts exactly `per_period` rejected
              frames per period with the fault active, summed over `kinds` ("a+b"); every
              other kind stays at zero.
    """
    fault: int = 0
    rejected: tuple[str, int] | None = None

    def text(self) -> str:
        what = f"FAULT `{Fault(self.fault).name.lower()}`" if self.fault else "absorbed"
        if self.rejected:
            kinds, n = self.rejected
            what += f"; rejected {kinds.replace('+', ' + ')} = {n}/period"
        return what


@dataclass(frozen=True)
class Bound:
    """Detection bound: text for the document, value in seconds from the configuration."""
    text: str
    seconds: Callable[[Config], float]


@dataclass(frozen=True)
class Row:
    """One fault of the matrix (see the module docstring)."""
    name: str
    injection: str
    kind: str = ""                      # plant_sim fault kind ('' = controller-side)
    periods: int | None = None          # duration in control periods; None = to the end
    hook: str = ""                      # controller-side injection (see test_fault_matrix)
    sets: tuple[str, ...] = ()
    armed_sets: tuple[str, ...] = ()    # extra settings for the ARMED phase only
    armed: Outcome | None = None        # None: not applicable in this phase
    running: Outcome | None = None
    bound: Bound | None = None
    anchor: str = "injection"           # what the bound counts from
    reaction: str = ""
    recovery: str = ""
    tracking_tol_m: float = 0.0         # absorbed while RUNNING: max |tip − clean tip|
    #: absorbed while RUNNING by following it (None: judged against the clean tip instead):
    #: max |measured − reference| the loop sees after the injection
    follow_tol_m: float | None = None
    value: float | None = None          # a value fault's value (spindle_step's relative step)

    @property
    def id(self) -> str:
        return self.name.replace(" ", "_").replace("(", "").replace(")", "")

    def fault_specs(self, t_s: float, dt_s: float) -> list[str]:
        if not self.kind:
            return []
        if self.value is not None:
            return [f"{self.kind}@{t_s:.6g}:{self.value:g}"]
        dur = "" if self.periods is None else f":{self.periods * dt_s:.6g}"
        return [f"{self.kind}@{t_s:.6g}{dur}"]


def _dt(c: Config) -> float:
    return 1.0 / c.loop.rate_hz


SENSOR_BOUND = Bound("sensor_timeout_cycles·Δt (5 ms)",
                     lambda c: c.safety.sensor_timeout_cycles * _dt(c))
INNOVATION_BOUND = Bound("10 ms (innovation_limit_m = 20 µm, machining profile)",
                         lambda c: 0.010)
SAME_CYCLE = Bound("same cycle", lambda c: 0.0)
FAULT_REACTION = "ramp to 0 A within ramp_down_s, then amplifier disabled; latched"
ABSORB_REACTION = "spoiled frame counted by kind; tracking continues"
SENSOR_RECOVERY = "clear → IDLE; re-arms once valid TipPosition frames arrive again"
NONE_NEEDED = "nothing to recover"
# A status every cycle: at the default 100 Hz the AmplifierStatus samples of the 100 Hz
# profile all fall on one phase of it (aliasing), where a faulty amplifier may look right.
EVERY_CYCLE_STATUS = "plant_sim.status_rate_hz=2000"

ROWS: tuple[Row, ...] = (
    Row("sensor_stop", "no TipPosition frames", "sensor_stop",
        armed=Outcome(Fault.SENSOR_TIMEOUT), running=Outcome(Fault.SENSOR_TIMEOUT),
        bound=SENSOR_BOUND, reaction=FAULT_REACTION, recovery=SENSOR_RECOVERY),
    Row("sensor_stop (2 frames)", "two TipPosition frames missing", "sensor_stop", 2,
        armed=Outcome(), running=Outcome(), reaction="< sensor_timeout_cycles: the Kalman "
        "filter predicts through the gap", recovery=NONE_NEEDED,
        tracking_tol_m=0.1e-6),
    Row("sensor_stuck", "position frozen, counter and CRC valid", "sensor_stuck",
        armed=Outcome(), running=Outcome(Fault.INNOVATION), bound=INNOVATION_BOUND,
        reaction="ARMED: undetectable and harmless (the tip rests, no current). RUNNING: "
        + FAULT_REACTION, recovery="clear → IDLE → ARMED (a stuck sensor at rest reads "
        "right; it is caught again once RUNNING)"),
    Row("sensor_garbage", "random payloads on the TipPosition ID", "sensor_garbage",
        armed=Outcome(Fault.SENSOR_TIMEOUT, ("bad_length+bad_crc", 1)),
        running=Outcome(Fault.SENSOR_TIMEOUT, ("bad_length+bad_crc", 1)),
        bound=SENSOR_BOUND, reaction=FAULT_REACTION, recovery=SENSOR_RECOVERY),
    Row("sensor_garbage (1 frame)", "one random TipPosition payload", "sensor_garbage", 1,
        armed=Outcome(0, ("bad_length+bad_crc", 1)),
        running=Outcome(0, ("bad_length+bad_crc", 1)), reaction=ABSORB_REACTION,
        recovery=NONE_NEEDED, tracking_tol_m=0.1e-6),
    Row("bad_crc", "TipPosition CRC byte corrupted", "bad_crc",
        armed=Outcome(Fault.SENSOR_TIMEOUT, ("bad_crc", 1)),
        running=Outcome(Fault.SENSOR_TIMEOUT, ("bad_crc", 1)),
        bound=SENSOR_BOUND, reaction=FAULT_REACTION, recovery=SENSOR_RECOVERY),
    Row("bad_crc (1 frame)", "one corrupted CRC", "bad_crc", 1,
        armed=Outcome(0, ("bad_crc", 1)), running=Outcome(0, ("bad_crc", 1)),
        reaction=ABSORB_REACTION, recovery=NONE_NEEDED, tracking_tol_m=0.1e-6),
    Row("counter_jump (1 frame)", "one TipPosition counter step of 8", "counter_jump", 1,
        armed=Outcome(0, ("counter_jump", 1)), running=Outcome(0, ("counter_jump", 1)),
        reaction="the decoder resynchronises on the rejected frame; "
        "the next one is accepted", recovery=NONE_NEEDED, tracking_tol_m=0.1e-6),
    Row("counter_jump", "every TipPosition counter steps by 8", "counter_jump",
        armed=Outcome(Fault.SENSOR_TIMEOUT, ("counter_jump", 1)),
        running=Outcome(Fault.SENSOR_TIMEOUT, ("counter_jump", 1)),
        bound=SENSOR_BOUND, reaction=FAULT_REACTION, recovery=SENSOR_RECOVERY),
    Row("sensor_delay (2 periods)", "TipPosition frames 4 periods late for 2 periods",
        "sensor_delay", 2, armed=Outcome(), running=Outcome(),
        reaction="the late frames arrive together after the gap, in "
        "counter order; the newest is used", recovery=NONE_NEEDED, tracking_tol_m=0.1e-6),
    Row("sensor_delay", "TipPosition frames 4 periods late", "sensor_delay",
        armed=Outcome(Fault.SENSOR_TIMEOUT), running=Outcome(Fault.SENSOR_TIMEOUT),
        bound=SENSOR_BOUND,
        reaction="every sample is older than the design's sensor delay + Δt/2: not fused "
        "(stale) and not counted by the sensor watchdog, which trips; " + FAULT_REACTION,
        recovery=SENSOR_RECOVERY),
    Row("noise_burst", "10 µm RMS measurement noise", "noise_burst",
        armed=Outcome(), running=Outcome(Fault.INNOVATION), bound=INNOVATION_BOUND,
        reaction="ARMED: no current; the innovation is checked only while RUNNING and "
        "the readings stay in the envelope. RUNNING: " + FAULT_REACTION,
        recovery="clear → IDLE → ARMED"),
    Row("amp_heartbeat_loss", "no AmplifierStatus frames", "amp_heartbeat_loss",
        armed=Outcome(Fault.AMP_HEARTBEAT), running=Outcome(Fault.AMP_HEARTBEAT),
        bound=Bound("heartbeat_timeout_s + Δt (20.5 ms)",
                    lambda c: c.safety.heartbeat_timeout_s + _dt(c)),
        reaction=FAULT_REACTION, recovery="clear → IDLE; re-arms once AmplifierStatus "
        "frames arrive again"),
    Row("amp_heartbeat_loss (10 ms)", "AmplifierStatus missing for 10 ms",
        "amp_heartbeat_loss", 20, armed=Outcome(), running=Outcome(),
        reaction="< heartbeat_timeout_s", recovery=NONE_NEEDED,
        tracking_tol_m=0.0),
    Row("amp_fault (1 period)", "AmplifierStatus reports FAULT for one period", "amp_fault",
        1, armed=Outcome(Fault.AMP_FAULT), running=Outcome(Fault.AMP_FAULT),
        bound=Bound("Δt", _dt), reaction=FAULT_REACTION + " (however brief the "
        "amplifier fault)", recovery="clear → IDLE; re-arms once the amplifier "
        "reports no fault"),
    Row("bus_flood", "20 frames/period on unknown IDs", "bus_flood",
        armed=Outcome(0, ("unknown_id", 20)), running=Outcome(0, ("unknown_id", 20)),
        reaction="≤ 256 frames read per cycle; tracking "
        "bit-identical to the clean run", recovery=NONE_NEEDED,
        tracking_tol_m=0.0),
    Row("amp_stuck", "amplifier output holds its setpoint, reports ENABLED", "amp_stuck",
        sets=(EVERY_CYCLE_STATUS,), armed=Outcome(), running=Outcome(Fault.INNOVATION),
        bound=INNOVATION_BOUND, reaction="ARMED: undetectable and harmless (held at 0 A). "
        "RUNNING: the tip leaves the estimate before the measured current leaves the "
        "commands' band by amp_tracking_tolerance_A; " + FAULT_REACTION + " (the stuck "
        "output follows only the disable)", recovery="clear → IDLE → ARMED"),
    Row("amp_gain", "amplifier output at 0.5 × its setpoint, reports ENABLED", "amp_gain",
        sets=(EVERY_CYCLE_STATUS,), armed=Outcome(), running=Outcome(Fault.AMP_TRACKING),
        bound=Bound("10 ms + amp_tracking_cycles·Δt (12.5 ms: within one profile period "
                    "the command passes 2·amp_tracking_tolerance_A = 0.2 A)",
                    lambda c: 0.010 + c.safety.amp_tracking_cycles * _dt(c)),
        reaction="ARMED: undetectable and harmless (0.5 × 0 A). RUNNING: " + FAULT_REACTION,
        recovery="clear → IDLE → ARMED"),
    Row("bus refuses sends", "bus.send raises CanError for max_tx_errors_in_row + 1 sends",
        hook="tx_refused", sets=("safety.max_tx_errors_in_row=2",),
        armed=Outcome(Fault.TX_FAILED), running=Outcome(Fault.TX_FAILED),
        bound=Bound("(max_tx_errors_in_row + 1)·Δt",
                    lambda c: (c.safety.max_tx_errors_in_row + 1) * _dt(c)),
        reaction=FAULT_REACTION + " (the refusal ends with the fault here; a bus that stays "
        "refused leaves only the amplifier's own watchdog, plant_sim.watchdog_s, to stop the "
        "current)", recovery="clear → IDLE; re-arms once the bus accepts a send again"),
    Row("envelope", "tip reading outside [envelope_min_m, envelope_max_m]", hook="envelope",
        sets=("safety.envelope_max_m=6e-5",),
        armed_sets=("safety.envelope_min_m=-5e-6", "safety.envelope_max_m=5e-6",
                    f'plant_sim.faults=["noise_burst@{T_ARMED_S}"]'),
        armed=Outcome(Fault.ENVELOPE), running=Outcome(Fault.ENVELOPE), bound=SAME_CYCLE,
        anchor="first reading outside the envelope",
        reaction=FAULT_REACTION + " (tested: ARMED, a noise burst on a ±5 µm envelope; "
        "RUNNING, the profile crossing a 60 µm one)",
        recovery="clear → IDLE; re-arms once the reading is inside the envelope"),
    Row("non-finite command", "the feedback returns NaN", hook="nan_feedback",
        running=Outcome(Fault.NONFINITE), bound=SAME_CYCLE,
        reaction=FAULT_REACTION + "; the NaN is never sent (the ramp starts from the last "
        "finite command)", recovery="clear → IDLE → ARMED"),
    Row("overrun stall", "the loop misses max_overrun_streak + 1 deadlines at once",
        hook="stall", sets=("safety.max_overrun_streak=2",),
        armed=Outcome(Fault.OVERRUN_STREAK), running=Outcome(Fault.OVERRUN_STREAK),
        bound=Bound("(max_overrun_streak + 1)·Δt",
                    lambda c: (c.safety.max_overrun_streak + 1) * _dt(c)),
        reaction=FAULT_REACTION + " (RUNNING: `innovation` trips in the same cycle, the "
        "amplifier held its setpoint through the stall)",
        recovery="clear → IDLE; re-arms at the first cycle on time"),
    Row("overrun streak", "max_overrun_streak + 1 late cycles in a row, 1 deadline each",
        hook="late_cycles", sets=("safety.max_overrun_streak=2",),
        armed=Outcome(Fault.OVERRUN_STREAK), running=Outcome(Fault.OVERRUN_STREAK),
        bound=Bound("2·(max_overrun_streak + 1)·Δt",
                    lambda c: 2 * (c.safety.max_overrun_streak + 1) * _dt(c)),
        reaction=FAULT_REACTION, recovery="clear → IDLE; re-arms at the first cycle on time"),
    Row("latency step", f"the sensor's latency steps by {LATENCY_STEP_S * 1e6:.0f} µs "
        "(the emulator's delay line, from 1 ns)", hook="latency_step",
        sets=("plant_sim.sensor_latency_s=1e-9",),
        armed=Outcome(), running=Outcome(Fault.LATENCY),
        bound=Bound("50 ms (the estimate's memory; it may act from 115 ms after the start)",
                    lambda c: 0.05),
        reaction=FAULT_REACTION + " (ARMED: no estimate, no feedback to mislead; RUNNING: "
        "the innovation's latency estimate, less 3σ, leaves design.delay_uncertainty_s + "
        "latency_fault_margin_s)",
        recovery="clear → IDLE → ARMED (the design must be corrected: a restart faults again)"),
    Row("spindle_step", "the spindle's speed steps by +1 % (inside reference.rpm_band; the "
        "schedule is played by the encoder's angle)",
        "spindle_step", value=0.01, armed=Outcome(), running=Outcome(),
        reaction="followed: the loop reads the schedule at the new speed's angle (the tip "
        "moves with the part, not with the clean run; the part is judged at the true angle, "
        "tests/sim/test_angle_sync.py)", recovery=NONE_NEEDED, follow_tol_m=0.3e-6),
    Row("spindle out of band", "the spindle's speed steps by +5 % (outside reference.rpm_band "
        "= 2 %)", "spindle_step", value=0.05, armed=Outcome(),
        running=Outcome(Fault.SPINDLE),
        bound=Bound("the speed window (16 samples) + 1 cycle",
                    lambda c: 17 / c.loop.rate_hz),
        reaction=FAULT_REACTION + " (RUNNING only: ARMED does not need the spindle)",
        recovery="clear → IDLE; starts again inside the band"),
    Row("encoder_stop", "the spindle's angle stops while the positions come on (classic CAN: "
        "no SpindleAngle frames)", "encoder_stop", armed=Outcome(),
        running=Outcome(Fault.SPINDLE), bound=SENSOR_BOUND,
        reaction=FAULT_REACTION + " (RUNNING only: ARMED does not need the spindle; before, "
        "the loop played on an extrapolated angle to the end of the part)",
        recovery="clear → IDLE; starts again once the angle is back"),
    Row("recorder lost", "the recorder stops (alive() false)", hook="recorder_dead",
        armed=Outcome(Fault.RECORDER_LOST), running=Outcome(Fault.RECORDER_LOST),
        bound=Bound("1/20 s (alive() polled at 20 Hz)", lambda c: 1 / 20),
        reaction=FAULT_REACTION, recovery="clear → IDLE; re-arms only once a recorder is "
        "alive again"),
)


def _cell(o: Outcome | None) -> str:
    return "—" if o is None else o.text()


def render_markdown(rows: tuple[Row, ...] = ROWS) -> str:
    """The matrix as a markdown table (what the document holds between the markers)."""
    head = ("| fault | injected | ARMED | RUNNING | detection bound | reaction | recovery |\n"
            "| --- | --- | --- | --- | --- | --- | --- |")
    lines = [head]
    for r in rows:
        src = f"`{r.kind}`" if r.kind else "controller"
        dur = "" if r.periods is None else f", {r.periods} period{'s' * (r.periods > 1)}"
        bound = "—" if r.bound is None else r.bound.text
        if r.bound is not None and r.anchor != "injection":
            bound += f" (from the {r.anchor})"
        lines.append(f"| {r.name} | {r.injection} ({src}{dur}) | {_cell(r.armed)} | "
                     f"{_cell(r.running)} | {bound} | {r.reaction} | {r.recovery} |")
    return "\n".join(lines) + "\n"


def doc_table(text: str) -> str:
    """The part of the document between the markers."""
    head, sep, rest = text.partition(BEGIN + "\n")
    table, sep2, _ = rest.partition(END)
    if not sep or not sep2:
        raise ValueError(f"{DOC}: markers {BEGIN} / {END} not found")
    return table


def write_doc(path: Path = DOC) -> None:
    text = path.read_text()
    old = doc_table(text)
    path.write_text(text.replace(BEGIN + "\n" + old + END,
                                 BEGIN + "\n" + render_markdown() + END))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"rewrite the table in {DOC}")
    if ap.parse_args().write:
        write_doc()
    else:
        print(render_markdown(), end="")
