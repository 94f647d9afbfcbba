"""Repetitive control across revolutions, offline side: design of the learner (Eq. (1)),
its start-up stability check (Eq. (2)) and the learned table's file. The learner that runs
in the loop is `rtctl.runtime.learner`.

- `rtctl.learning.design`: `design_learning` (filters, phase gain, window, fades);
- `rtctl.learning.stability`: the loop model T(z), `stability_report`, `check_stability`;
- `rtctl.learning.table_file`: `table_path`, `save_table`, `load_table`.
"""

from __future__ import annotations

import numpy as np

from rtctl.config.schema import Config
from rtctl.design.schedule import Schedule
from rtctl.learning.design import (
    MATRIX_MAX_SAMPLES,
    design_angle_learning,
    design_learning,
    learning_window,
    period_samples,
    zero_phase_lowpass,
)
from rtctl.learning.errors import LearningError
from rtctl.learning.margins import MarginError, check_margins
from rtctl.learning.stability import (
    StabilityReport,
    check_stability,
    controller_state_space,
    loop_response,
    rod_dc_gain_m_per_N,
    stability_report,
)
from rtctl.learning.table_file import (
    TABLE_FORMAT,
    TABLE_VERSION,
    load_table,
    save_table,
    table_path,
)
from rtctl.runtime.learner import (
    AngleLearner,
    LearningDesign,
    LearningTableError,
    RepetitiveLearner,
    angle_learner,
    update_table,
)

__all__ = [
    "MATRIX_MAX_SAMPLES", "TABLE_FORMAT", "TABLE_VERSION", "AngleLearner", "LearningDesign",
    "LearningError", "design_angle_learning",
    "LearningTableError", "MarginError", "RepetitiveLearner", "StabilityReport",
    "check_margins", "check_stability",
    "controller_state_space", "design_learning", "learner_for", "learner_from_config",
    "learning_window", "load_table", "loop_response", "period_samples", "rod_dc_gain_m_per_N",
    "save_table", "stability_report", "table_path", "update_table", "zero_phase_lowpass",
]


def learner_from_config(cfg: Config, sched: Schedule, *, feedback: bool = True,
                        table_A_per_m: np.ndarray | None = None,
                        period_s: float | None = None,
                        compiled: bool = True) -> RepetitiveLearner:
    """Design, check (raises LearningError) and build the learner, optionally pre-learned
    (an angle learner on the compiled core unless `compiled` is false or it is not built)."""
    if getattr(sched, "layout", "time") == "orbit":
        design = design_angle_learning(cfg, sched, feedback=feedback)
        check_stability(design, sched)
        return angle_learner(design, table_A_per_m, compiled=compiled)
    design = design_learning(cfg, sched, feedback=feedback, period_s=period_s)
    check_stability(design, sched)
    return RepetitiveLearner(design, table_A_per_m)


def learner_for(cfg: Config, sched: Schedule, controller: str,
                table_A_per_m: np.ndarray | None = None, *,
                compiled: bool = True) -> RepetitiveLearner | None:
    """The learner when the controller (`…-learning`) or `learning.enabled` asks for one.

    Raises LearningError (a ConfigError, exit 78) for a setting learning cannot work with or
    beyond the stability bound. Called at start-up by `rtctl run` and `rtctl sim` before
    energizing, it first checks the LQG loop's gain and phase margins over the configured
    latencies and their uncertainty (`rtctl.learning.margins.check_margins`, MarginError).
    """
    check_margins(cfg, sched, controller)
    if not (controller.endswith("-learning") or cfg.learning.enabled):
        return None
    return learner_from_config(cfg, sched, feedback="lqg" in controller,
                               table_A_per_m=table_A_per_m, compiled=compiled)
