"""The configuration schema: one frozen dataclass per TOML section.

Every key carries its unit, range and meaning in its field metadata; the loader
(`rtctl.config.load`) validates against it and the README's configuration reference is
rendered from it. All values are SI. Table 1 of the paper keeps its key names (`kL`, `cL`,
`mL`, `YM`, `A`, `L`, `cD`, `a1`, `c1`, `b`, `Hc`, `c`, `MR`, `chi_m`, `M0`) everywhere,
including the emulator's mismatch factors.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

#: Table 1 parameter names (plus rho) that the emulator's mismatch factors may scale.
TABLE1_KEYS = (
    "kL", "cL", "mL", "YM", "A", "L", "cD", "rho",
    "a1", "M0", "c1", "b", "Hc", "c", "MR", "chi_m",
)


def _f(default: Any, doc: str, unit: str = "", lo: float | None = None,
       hi: float | None = None, choices: tuple = (), lo_open: bool = False,
       allowed: str = "") -> Any:
    """A schema field: default, docs, unit and allowed range (lo/hi inclusive unless lo_open).

    Every number (a float key, and each number inside a list or table key) must be finite:
    no key takes ±inf or NaN. `allowed` describes, for the reference's "allowed" column, what
    a list or table key holds or a rule the loader checks beyond lo/hi (a cross-key or
    protocol bound, see `rtctl.config.checks`).
    """
    meta = {"doc": doc, "unit": unit, "lo": lo, "hi": hi, "choices": choices, "lo_open": lo_open,
            "allowed": allowed}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


#: Controller names (`--controller`): which parts of the control law run in the loop. Part of
#: the configuration vocabulary, so commands list them without loading the runtime.
CONTROLLERS = ("nonlinear-lqg", "nonlinear-open", "linear-lq", "linear-lqg",
               "nonlinear-lqg-learning")

@dataclass(frozen=True)
class PlantConfig:
    """Rod and damped-oscillator load (Table 1; Eqs. 9–19, Appendix)."""
    kL: float = _f(1.5e7, "load stiffness", "N/m", 0, lo_open=True)
    cL: float = _f(1.5e3, "load damping", "N*s/m", 0)
    mL: float = _f(0.47, "load (tool) mass", "kg", 0, lo_open=True)
    YM: float = _f(3.0e10, "Young's modulus at constant magnetization Y^M", "N/m^2", 0,
                   lo_open=True)
    A: float = _f(5.0e-4, "rod cross-section area", "m^2", 0, lo_open=True)
    L: float = _f(0.1, "rod length", "m", 0, lo_open=True)
    cD: float = _f(3.7e6, "Kelvin-Voigt damping coefficient c_D", "N*s/m^2", 0)
    rho: float = _f(9250.0, "rod density (Terfenol-D; not in Table 1)", "kg/m^3", 0,
                    lo_open=True)
    elements: int = _f(8, "number of finite elements N", "", 1, 256)


@dataclass(frozen=True)
class HysteresisConfig:
    """Homogenized energy model in the piecewise-linear limit (Eqs. 5–7)."""
    c1: float = _f(6.1e-5, "Table 1 density scale; informational: the density is normalized "
                   "to unit mass over the quadrature domain", "m/A", 0)
    b: float = _f(1.5e4, "interaction-field standard deviation (Eq. 7)", "A/m", 0, lo_open=True)
    Hc: float = _f(3.3e3, "mean coercive field H̄c (Eq. 7)", "A/m", 0, lo_open=True)
    c: float = _f(0.65, "coercive-field variability; lognormal log-std is sqrt(2)*c", "", 0,
                  lo_open=True)
    MR: float = _f(3.7e4, "local remanence magnetization M_R", "A/m", 0)
    chi_m: float = _f(15.0, "reversible susceptibility χ_m (> 0: the linearized coupling "
                      "2 A a1 M0 χ_m must not vanish)", "", 0, lo_open=True)
    points: int = _f(64, "design-model quadrature points per axis (Hc and HI)", "", 2, 1024)


@dataclass(frozen=True)
class ActuatorConfig:
    """Magnetomechanical coupling, coil and amplifier."""
    a1: float = _f(1.5e-4, "magnetostrictive coefficient a_1 (> 0: the field must move the "
                   "rod)", "N/A^2", 0, lo_open=True)
    M0: float = _f(2.75e5, "permanent-magnet bias magnetization M_0 (> 0: without bias the "
                   "linearized coupling 2 A a1 M0 χ_m vanishes)", "A/m", 0, lo_open=True)
    force_law: str = _f("quadratic", "F = A a1 (M^2 - M0^2) (Eq. 11 with bias) or its "
                        "linearization 2 A a1 M0 (M - M0) (Eq. 28)", "",
                        choices=("quadratic", "linear"))
    turns_per_m: float = _f(1.0e4, "coil turns per metre: field = turns_per_m * current",
                            "1/m", 0, lo_open=True)
    current_limit_A: float = _f(3.0, "amplifier current limit (symmetric)", "A", 0,
                                lo_open=True)
    slew_limit_A_per_s: float = _f(2.0e4, "amplifier current slew limit", "A/s", 0,
                                   lo_open=True)
    hold: str = _f("linear", "amplifier hold between setpoints: each setpoint is the current at "
                   "the next period boundary, reached by a linear ramp over the period "
                   "(first-order hold) or stepped to there and held for the period after "
                   "(zero-order hold)", "", choices=("linear", "zero"))
    lookahead_cycles: int = _f(1, "look-ahead setpoints each CurrentCommand carries and the "
                               "amplifier plays through a controller stall of up to this many "
                               "cycles (docs/protocol.md, Look-ahead)", "cycles", 0, 24,
                               allowed="classic CAN: 0 … 1; can.fd: 0 … 24")


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference tip profile r(t) (above the rest position)."""
    kind: str = _f("machining", "profile: machining (rpm, lobes), paper (ramp-oscillate-ramp) "
                   "or polar (radius deviation against spindle angle from "
                   "reference.profile_file)", "", choices=("machining", "paper", "polar"))
    profile_file: str = _f("", "polar profile: a TOML or CSV file of radius deviation against "
                           "angle (periodic; optional axial sections)", "",
                           allowed="polar: required")
    feed_m_per_rev: float = _f(0.0, "polar profile: axial feed per revolution, to blend the "
                               "profile's axial sections (0 = the first section only)", "m",
                               0, 1e-2)
    sync: str = _f("angle", "what plays the schedule: angle = the measured spindle angle "
                   "(extrapolated over the sample's age); time = the time from start. The "
                   "paper profile is a function of time and always plays by time", "",
                   choices=("angle", "time"))
    encoder_counts: int = _f(65536, "the spindle encoder's counts per revolution, as the "
                             "controller reads them (the emulator's encoder: "
                             "plant_sim.encoder_counts)", "1/rev", 4, 1 << 24)
    rpm_band: float = _f(0.02, "relative band of spindle speed around reference.rpm the angle-"
                         "synchronous schedule serves without redesign", "", 0, 0.5)
    rpm: float = _f(3000.0, "spindle speed", "rev/min", 0, lo_open=True,
                    allowed="machining: rpm / 60 · lobes · highest harmonic order < "
                    "loop.rate_hz / 2")
    lobes: int = _f(2, "lobes per revolution (2 = oval)", "", 1, 64, allowed="see rpm")
    stroke_m: float = _f(100e-6, "peak-to-peak stroke", "m", 0, 1e-3)
    offset_m: float = _f(0.0, "lowest point of the profile above the rest position", "m",
                         -1e-4, 1e-3)
    ramp_s: float = _f(0.05, "smooth ramp-in and ramp-out time", "s", 0,
                       allowed="2 · ramp_s < duration_s")
    duration_s: float = _f(0.5, "profile duration including the ramps", "s", 0, 600,
                           lo_open=True)
    harmonics: list = _f([], "extra harmonics of the lobe frequency: list of "
                         "[order, relative amplitude, phase_rad]", "",
                         allowed="[integer ≥ 1, finite, finite] each; see rpm")
    frequency_hz: float = _f(2.0, "paper profile: oscillation frequency", "Hz", 0, lo_open=True,
                             allowed="paper: < loop.rate_hz / 2")

    @property
    def by_angle(self) -> bool:
        """The schedule is played by the spindle's angle: sync = "angle" on a part in the
        angle domain (machining, polar); the paper profile plays by time whatever sync says."""
        return self.sync == "angle" and self.kind != "paper"


@dataclass(frozen=True)
class DesignConfig:
    """Offline optimal design (Eqs. 31–57)."""
    Q: float = _f(1e12, "tracking penalty Q (Eqs. 24, 33)", "1/(m^2*s)", 0, lo_open=True)
    R: float = _f(1e-10, "field penalty R (Eqs. 24, 33)", "m^2/(A^2*s)", 0, lo_open=True)
    P: float = _f(-1.0, "terminal penalty P; negative means P = C Π C^T (paper)", "1/m^2")
    q1: float = _f(1e16, "perturbation penalty on tip displacement (Eq. 49)", "1/(m^2*s)", 0)
    q2: float = _f(1e10, "perturbation penalty on tip velocity (Eq. 49); 1e10 keeps the loop "
                   "stable with one unmodelled sample of delay at twice the gain (the paper's "
                   "1e11 is slow, 1e9 fast but fragile)", "s/m^2", 0)
    R_fb: float = _f(1e-12, "perturbation field penalty R (Eq. 48)", "m^2/(A^2*s)", 0,
                     lo_open=True)
    V: float = _f(1.0, "process-noise intensity of a white tip force (δG); per-sample "
                  "variance V/Δt (the paper's 1e8 leaves the filter no authority)", "N^2*s", 0)
    W: float = _f(2e-17, "measurement-noise intensity w (Eq. 55); discrete variance W/Δt "
                  "(2e-17 = 0.2 µm RMS at 2 kHz; the paper's 1e-7 is 14 mm)", "m^2*s", 0,
                  lo_open=True)
    disturbance_state: bool = _f(True, "augment the Kalman filter with a constant-force "
                                 "disturbance state (integral action)", "")
    Vd: float = _f(1e7, "random-walk intensity of the disturbance force state", "N^2/s", 0)
    delay_s: float = _f(0.0, "known command delay δt: modelled in the LQG and compensated by "
                        "solving the schedule against r(t + δt) (δν of Eq. 51 is stored too); "
                        "any fraction of a period", "s", 0, 1.0)
    sensor_delay_s: float = _f(0.0, "known age of each position sample when the loop reads it "
                               "(sensor and bus latency): modelled exactly in the Kalman filter "
                               "(delayed-output states) and compared with the nominal output at "
                               "the sample's instant; any fraction of a period", "s", 0, 1.0)
    delay_uncertainty_s: float = _f(0.0, "how far the true sensor latency may be from "
                                    "design.sensor_delay_s: the Kalman filter treats the "
                                    "timing error ṙ·δτ as measurement noise (intensity "
                                    "(ṙ_rms δτ)² × the profile's period added to design.W)",
                                    "s", 0, 1e-3)
    tolerance: float = _f(1e-6, "relative convergence tolerance of the nonlinear solve", "",
                          0, 1, lo_open=True)
    max_iterations: int = _f(50, "iteration limit of the nonlinear solve", "", 1, 10000)
    holder_stiffness_N_per_m: float = _f(0.0, "the tool holder's stiffness between the "
                                         "sensed tip and the cutting edge, as the integrator "
                                         "measured it (0 = rigid: no compensation); with "
                                         "design.cut_specific_force_N_per_m2 the design "
                                         "targets the tip at r + F/k_h so that the edge cuts r "
                                         "(rtctl.design.holder)", "N/m", 0, 1e12)
    cut_specific_force_N_per_m2: float = _f(0.0, "the cutting force's specific force k_c "
                                            "(Kienzle, exponent 1) the compensation assumes: "
                                            "F = k_c f max(0, d0 + r − μ r one revolution "
                                            "earlier)", "N/m^2", 0, 1e10)
    cut_feed_m: float = _f(2e-4, "feed per revolution f the compensation assumes", "m", 0,
                           1e-2, lo_open=True)
    cut_depth_m: float = _f(2e-4, "depth of cut at the rest position d0 the compensation "
                            "assumes", "m", 0, 1e-2)
    cut_overlap: float = _f(0.0, "regenerative overlap μ the compensation assumes", "", 0, 1)
    initial_state: str = _f("paper", "magnetic state the design's HEM starts in, at H = 0 with "
                            "its remanence absorbed in M0 (rod at rest): paper = demagnetized, "
                            "then +prefield (Section 4.1.1), then 0; demagnetized; saturated",
                            "", choices=("paper", "demagnetized", "saturated"))
    prefield_A_per_m: float = _f(0.0, "peak of the paper's pre-field before control (0 = "
                                 "actuator.current_limit_A × actuator.turns_per_m)", "A/m", 0,
                                 1e8)


@dataclass(frozen=True)
class LoopConfig:
    """The realtime loop."""
    rate_hz: float = _f(2000.0, "control rate", "Hz", 1, 20000,
                        allowed="worst-case bus load of two data frames a cycle and the "
                        "heartbeats ≤ 100 % at can.bitrate (and can.data_bitrate with can.fd); "
                        "classic 1 Mbit/s: up to ~3.6 kHz")
    busy_wait_us: float = _f(150.0, "busy-wait tail before each deadline", "us", 0, 5000)
    sched_fifo: bool = _f(False, "request SCHED_FIFO", "")
    priority: int = _f(50, "SCHED_FIFO priority", "", 1, 99)
    cpu: int = _f(-1, "pin the loop to this CPU (-1 = no affinity)", "", -1, 1023)
    mlockall: bool = _f(False, "lock memory (mlockall)", "")
    gc_freeze: bool = _f(True, "gc.freeze() and no collection inside the loop", "")
    stalls: list = _f([], "lockstep only: injected controller stalls 'stall@start_s:cycles' "
                      "(the loop skips that many cycles from start_s, as if it lost the CPU)",
                      "", allowed="start_s finite 0 … 1e9, cycles 1 … 1000")


@dataclass(frozen=True)
class CanConfig:
    """Bus and protocol."""
    interface: str = _f("virtual", "python-can interface name", "")
    channel: str = _f("rtctl", "python-can channel", "")
    bitrate: int = _f(1000000, "nominal bitrate", "bit/s", 10000, 1000000)
    fd: bool = _f(False, "use the CAN FD data frames", "")
    data_bitrate: int = _f(5000000, "CAN FD data-phase bitrate", "bit/s", 1000000, 8000000)
    control_id: int = _f(0x100, "arbitration ID of Control", "", 0, 0x7FF,
                         allowed="distinct IDs")
    tip_position_id: int = _f(0x110, "arbitration ID of TipPosition", "", 0, 0x7FF,
                              allowed="distinct IDs")
    current_command_id: int = _f(0x120, "arbitration ID of CurrentCommand", "", 0, 0x7FF,
                                 allowed="distinct IDs")
    amplifier_status_id: int = _f(0x130, "arbitration ID of AmplifierStatus", "", 0, 0x7FF,
                                  allowed="distinct IDs")
    controller_heartbeat_id: int = _f(0x140, "arbitration ID of ControllerHeartbeat", "", 0,
                                      0x7FF, allowed="distinct IDs")
    max_counter_delta: int = _f(3, "largest accepted rolling-counter step (frames lost)", "",
                                1, 14)
    sync: bool = _f(False, "synchronous cycles: the controller sends a SYNC at the start of "
                    "each cycle, the sensor samples on it, the amplifier applies the command "
                    "received after SYNC k at SYNC k+1 (docs/protocol.md, Sync mode)", "")
    sync_id: int = _f(0x080, "arbitration ID of Sync", "", 0, 0x7FF, allowed="distinct IDs")
    sensor_conversion_s: float = _f(0.0, "the sensor's documented conversion time: its sample "
                                    "shows the tip this long before its sampling instant",
                                    "s", 0, 0.01)


@dataclass(frozen=True)
class SafetyConfig:
    """Watchdogs, envelope and fault reaction."""
    sensor_timeout_cycles: int = _f(10, "cycles without a valid sensor frame before FAULT", "",
                                    1, 100000)
    heartbeat_timeout_s: float = _f(0.02, "amplifier heartbeat timeout", "s", 0, 60,
                                    lo_open=True)
    envelope_min_m: float = _f(-50e-6, "lowest allowed tip position", "m",
                               allowed="< envelope_max_m")
    envelope_max_m: float = _f(150e-6, "highest allowed tip position", "m")
    innovation_limit_m: float = _f(20e-6, "largest allowed estimator innovation", "m", 0,
                                   lo_open=True)
    max_overrun_streak: int = _f(20, "missed deadlines in a row before FAULT", "", 1, 100000)
    ramp_down_s: float = _f(0.01, "time to ramp the current to zero on FAULT/stop", "s", 0, 10,
                            lo_open=True)
    max_tx_errors_in_row: int = _f(10, "sends refused by the bus in a row before FAULT "
                                   "(tx_failed)", "", 0, 100000)
    amp_tracking_tolerance_A: float = _f(0.1, "largest distance of the amplifier's measured "
                                         "current from its last three commands", "A", 0,
                                         lo_open=True)
    amp_tracking_cycles: int = _f(5, "cycles the measured current may stay outside that "
                                  "tolerance before FAULT (amp_tracking; judged at each "
                                  "AmplifierStatus sample)", "", 0, 100000)
    latency_fault_margin_s: float = _f(40e-6, "how far the controller's estimate of the loop's "
                                       "latency error (sensor plus command, from the "
                                       "innovation, less 3 sigma) may exceed "
                                       "design.delay_uncertainty_s before FAULT (latency; "
                                       "feedback controllers only)", "s", 0, 1.0)
    latency_error_limit_m: float = _f(0.3e-6, "the tracking error a latency error may cost "
                                      "before FAULT (latency): the loop faults when the "
                                      "profile's RMS slope times its latency-error estimate "
                                      "(less 3 sigma) exceeds this, whatever "
                                      "design.delay_uncertainty_s allows (only the sum of "
                                      "sensor and command latency is visible, and on the "
                                      "command path the error costs slope x error; 0.3 um is "
                                      "13.5 us on the default profile)", "m", 0,
                                      lo_open=True)
    predicted_error_limit_m: float = _f(1e-6, "the tip error a schedule may be predicted to "
                                        "leave (RMS, the design model refined in time between "
                                        "the samples: the schedule's intersample_check) "
                                        "before rtctl design, sim and run warn that the part "
                                        "is too fast for loop.rate_hz, naming a rate that "
                                        "would hold it (0 = never warn)", "m", 0, 1.0)


@dataclass(frozen=True)
class LogConfig:
    """Recording."""
    dir: str = _f("logs", "output folder", "")
    flush_s: float = _f(0.05, "MCAP flush period (SIGKILL loses at most this)", "s", 0.001, 0.1)
    max_file_bytes: int = _f(512 * 1024 * 1024, "rotate MCAP files above this size", "B",
                             1024)
    ring_records: int = _f(65536, "shared-memory ring capacity", "records", 16)
    rerun_decimation: int = _f(10, "stream every n-th cycle to rerun", "", 1)


@dataclass(frozen=True)
class PlantSimConfig:
    """The plant emulator (truth)."""
    scenario: str = _f("default", "the scenario this configuration builds on: a built-in "
                       "name or a scenario TOML file's path, applied before --config and "
                       "--set (`rtctl sim --scenario`); recorded in reports and logs", "",
                       allowed="default, shop-floor, realtime, or a path ending in .toml or "
                       "holding a /")
    mismatch: dict = _f({}, "factors applied to the design's Table 1 parameters, e.g. "
                        "mismatch.kL = 1.1", "",
                        allowed="Table 1 keys (and rho) = finite factor, 0.1 … 10")
    truth_parameters: dict = _f({}, "absolute Table 1 values of the truth, e.g. "
                                "truth_parameters.kL = 1.6e7: the emulator's actuator whatever "
                                "the design's [plant], [hysteresis] and [actuator] say (a key "
                                "here cannot also have a mismatch factor)", "SI",
                                allowed="Table 1 keys (and rho) = finite value > 0 (cL, cD "
                                "≥ 0)")
    sensor_noise_m: float = _f(0.0, "sensor noise (RMS)", "m", 0)
    latency_s: float = _f(0.0, "timing offset of the transducer behind the commands "
                          "(electronics delay, the paper's δt case)", "s", 0, 1)
    sensor_latency_s: float = _f(0.0, "position sensor measurement latency", "s", 0, 1)
    amplifier_hold: str = _f("linear", "the emulated amplifier's hold (as actuator.hold: the "
                             "setpoint a command carries is the current at the next period "
                             "boundary, ramped to or stepped to)", "",
                             choices=("linear", "zero"))
    amplifier_bandwidth_hz: float = _f(0.0, "first-order current-loop bandwidth (0 = ideal)",
                                       "Hz", 0)
    hysteresis_points: int = _f(128, "truth quadrature points per axis (design-model truth; "
                                "the independent truth samples 2·2¹⁶ hysterons)", "", 16, 1024)
    elements: int = _f(16, "truth finite elements", "", 1, 256)
    substeps: int = _f(8, "truth integration substeps per control period", "", 1, 1000,
                       allowed="divides the period round(1e9 / loop.rate_hz) ns")
    watchdog_s: float = _f(0.01, "amplifier command watchdog", "s", 0, 60, lo_open=True)
    status_rate_hz: float = _f(100.0, "AmplifierStatus heartbeat rate (also sent at once on a "
                               "state or fault-code change)", "Hz", 0, 20000, lo_open=True)
    seed: int = _f(1, "random seed of noise and faults", "", 0)
    cpu: int = _f(-1, "pin `plant-sim serve` to this CPU (-1 = no affinity; loop.cpu pins "
                  "the controller: two SCHED_FIFO processes on one CPU share its RT cap)",
                  "", -1, 1023)
    faults: list = _f([], "injected faults: 'kind@start_s[:duration_s]'; "
                      "'spindle_step@start_s:relative' steps the spindle speed", "",
                      allowed="finite start 0 … 1e9 s, duration > 0 … 1e9 s (none: never "
                      "ends)")
    drift: dict = _f({}, "slow drifts, e.g. drift.M0_per_s = -0.01 (relative per second)", "",
                     allowed="<Table 1 key>_per_s = finite, -1 … 1")
    disturbance: dict = _f({}, "disturbance force steps: disturbance.force_N, "
                           "disturbance.start_s", "", allowed="force_N, start_s = finite")
    truth: str = _f("independent", "the emulator's physics: independent = plant_sim.physics "
                    "(written from the paper apart from rtctl.model, docs/paper_reproduction.md); "
                    "design-model = the design model refined (TruthPlant, ~2.8x faster, for "
                    "sweeps)", "", choices=("independent", "design-model"))
    initial_state: str = _f("paper", "the truth's magnetic state before control, at H = 0 with "
                            "its remanence absorbed in M0 (rod at rest): paper = demagnetized, "
                            "then +prefield (Section 4.1.1), then 0; demagnetized; saturated; "
                            "random = an unknown history seeded by plant_sim.seed (independent "
                            "truth only)", "",
                            choices=("paper", "demagnetized", "saturated", "random"))
    prefield_A_per_m: float = _f(0.0, "peak of the paper's pre-field (0 = "
                                 "actuator.current_limit_A × actuator.turns_per_m)", "A/m", 0,
                                 1e8)
    coercive_reading: str = _f("dHc", "reading of Eq. 7's coercive-field density: dHc = a "
                               "density in H_c as Eq. 6 integrates (the design's), dlnHc = a "
                               "density over ln H_c (median coercive field 3.3 instead of 7.7 "
                               "kA/m; independent truth only)", "", choices=("dHc", "dlnHc"))
    # The machine around the rod (independent truth only; plant_sim.physics.machine). Each
    # effect is off at its default; the doc gives a typical magnitude and its source.
    coil_resistance_ohm: float = _f(0.0, "coil resistance: the amplifier needs R i + L di/dt "
                                    "and heats the coil by R i^2 (typical 2.5: ~1000 turns "
                                    "of 1 mm copper, 0.13 m a turn)", "ohm", 0, 1e3)
    coil_inductance_H: float = _f(0.0, "coil inductance (0 = off; typical 0.03: long "
                                  "solenoid mu0 n^2 l (mu_r A_rod + gap), n = 1e4/m, "
                                  "l = 0.1 m, mu_r = 5)", "H", 0, 10)
    amplifier_voltage_limit_V: float = _f(0.0, "amplifier output voltage limit with the coil "
                                          "inductance: beyond it the current slews at "
                                          "(V - R i)/L (0 = unlimited; typical 48, a common "
                                          "servo-amplifier bus)", "V", 0, 1e4)
    eddy_conductivity_S_per_m: float = _f(0.0, "rod conductivity for the eddy-current lag of "
                                          "its field, tau = mu0 mu_r sigma a^2/8 (0 = off; "
                                          "typical 1.7e6: Terfenol-D resistivity ~6e-7 ohm*m, "
                                          "ETREMA data sheet; a 25 mm rod gives skin depth "
                                          "17 mm at 100 Hz, tau 0.21 ms)", "S/m", 0, 1e8)
    eddy_relative_permeability: float = _f(5.0, "rod relative permeability for the eddy lag "
                                           "(Terfenol-D 3 ... 10, ETREMA data sheet)", "", 1,
                                           1e3)
    thermal_resistance_K_per_W: float = _f(0.0, "temperature rise per watt of coil I^2R loss "
                                           "(0 = off; typical 2: a small air-cooled "
                                           "actuator)", "K/W", 0, 1e3)
    thermal_time_constant_s: float = _f(600.0, "thermal time constant R_th C (typical "
                                        "300 ... 1800: ~0.5 kg of rod and coil, C ~ 300 J/K)",
                                        "s", 0, 1e6, lo_open=True)
    thermal_expansion_per_K: float = _f(0.0, "rod thermal expansion (typical 12e-6: "
                                        "Terfenol-D 11 ... 12 ppm/K, ETREMA data sheet; "
                                        "~1.1 um/K of tip over 0.1 m)", "1/K", -1e-4, 1e-4)
    thermal_chi_m_per_K: float = _f(0.0, "relative drift of chi_m with temperature (order of "
                                    "magnitude 3e-3: anisotropy falls with temperature)",
                                    "1/K", -0.1, 0.1)
    thermal_a1_per_K: float = _f(0.0, "relative drift of a1 with temperature (order of "
                                 "magnitude -3e-3: Terfenol-D's saturation strain falls with "
                                 "temperature)", "1/K", -0.1, 0.1)
    thermal_M0_per_K: float = _f(0.0, "relative drift of M0 with temperature (typical "
                                 "-1.2e-3: NdFeB bias magnet remanence -0.12 %/K)", "1/K",
                                 -0.1, 0.1)
    holder_stiffness_N_per_m: float = _f(0.0, "tool-holder stiffness between the sensed tip "
                                         "and the cutting edge (0 = rigid; typical 1e7 ... "
                                         "5e7: 10-40 N of cutting force deflect the edge "
                                         "0.2-4 um the sensor never sees)", "N/m", 0, 1e12)
    cut_specific_force_N_per_m2: float = _f(0.0, "cutting force along the tool axis per chip "
                                            "cross-section (0 = off; typical 5e8 for Al-Si "
                                            "piston alloys: ~20-30 N over the stroke at the "
                                            "typical feed and depth)", "N/m^2", 0, 1e10)
    cut_feed_m: float = _f(2e-4, "feed per revolution (chip width; typical 1e-4 ... 3e-4 "
                           "finishing)", "m", 0, 1e-2, lo_open=True)
    cut_depth_m: float = _f(2e-4, "depth of cut at the rest position (typical 1e-4 ... 5e-4 "
                            "finishing)", "m", 0, 1e-2)
    cut_overlap: float = _f(0.0, "regenerative overlap: the depth less this share of the edge "
                            "one revolution earlier (0 = round stock each revolution; 1 = "
                            "full overlap, regenerative chatter's term)", "", 0, 1)
    # The spindle (issue: spindle-synchronous machining). The part turns with the spindle;
    # the encoder's angle travels on the bus sampled with the tip.
    encoder_counts: int = _f(65536, "spindle encoder counts per revolution (with an index "
                             "pulse once a revolution)", "1/rev", 4, 1 << 24)
    spindle_speed_error: float = _f(0.0, "relative error of the spindle's true speed against "
                                    "reference.rpm (e.g. 0.01 = 1 % fast)", "", -0.5, 0.5)
    spindle_wander: float = _f(0.0, "relative RMS of a slow random walk of the spindle speed "
                               "(first-order, time constant plant_sim.spindle_wander_time_s)",
                               "", 0, 0.2)
    spindle_wander_time_s: float = _f(1.0, "correlation time of the speed wander", "s", 0,
                                      1e4, lo_open=True)
    spindle_ramp_per_s: float = _f(0.0, "relative change of the spindle speed per second over "
                                   "the session", "1/s", -1, 1)
    spindle_runout_m: float = _f(0.0, "once-per-revolution runout of the part against the "
                                 "tool (amplitude)", "m", 0, 1e-4)
    delta_e_per_Pa: float = _f(0.0, "Delta-E effect: relative change of Y^M per Pa of "
                               "compressive stress above the rest prestress (0 = off; "
                               "typical 2e-8, i.e. 2 %/MPa over the stroke's ~3 MPa; "
                               "Terfenol-D's modulus moves by tens of percent over 0-20 MPa "
                               "prestress)", "1/Pa", -1e-6, 1e-6)


@dataclass(frozen=True)
class LearningConfig:
    """Repetitive control across revolutions."""
    enabled: bool = _f(False, "learn a periodic correction table", "")
    gain: float = _f(0.3, "learning gain (checked against the stability bound at start-up)",
                     "", 0, 2)
    lead_cycles: int = _f(1, "phase lead in cycles", "", 0, 1000)
    filter_hz: float = _f(400.0, "zero-phase low-pass cut-off", "Hz", 0, lo_open=True)
    max_field_A_per_m: float = _f(3000.0, "bound of the correction table", "A/m", 0)


@dataclass(frozen=True)
class Config:
    """The whole configuration."""
    plant: PlantConfig = field(default_factory=PlantConfig)
    hysteresis: HysteresisConfig = field(default_factory=HysteresisConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    design: DesignConfig = field(default_factory=DesignConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    can: CanConfig = field(default_factory=CanConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    log: LogConfig = field(default_factory=LogConfig)
    plant_sim: PlantSimConfig = field(default_factory=PlantSimConfig)
    learning: LearningConfig = field(default_factory=LearningConfig)

    @property
    def dt_s(self) -> float:
        """Control period Δt = 1 / loop.rate_hz."""
        return 1.0 / self.loop.rate_hz
