"""Optional rerun live view, run inside the recorder process only.

Spec strings (``RecorderConfig.rerun``):

* ``""`` - no live view.
* ``"spawn"`` - start a local viewer and stream to it.
* ``"save:PATH"`` - write an ``.rrd`` file (what the tests use; never spawns anything).
* ``"connect"`` / ``"connect:URL"`` - stream to a running viewer, e.g.
  ``connect:rerun+http://127.0.0.1:9876/proxy``.

Every ``every``-th cycle (chosen by ``cycle % every == 0``, so independent of batch
boundaries) is sent with ``send_columns`` on timeline ``t`` (loop clock, as a duration):
positions and tracking error in um, fields in A/m, current in A, lateness/compute in us.
Rows are buffered and sent at most every ``send_period_s`` (default 50 ms, a 20 Hz refresh):
each ``send_columns`` call costs the same whether it carries one row or a hundred, and the
recorder drains its rings every ~2 ms, so sending per pass cost ~80 % of a core at 2 kHz.
``close`` sends what is left.

No analytics: before rerun is imported, the recorder process points ``XDG_CONFIG_HOME`` at a
private directory (``$TMPDIR/rtctl-rerun-config``) holding ``rerun/analytics.json`` with
analytics disabled (what ``rerun analytics disable`` writes). rerun 0.41 has no environment
switch for this; the spawned viewer inherits the setting. The user's own configuration is not
touched.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"

#: (entity path, scale, source): source is a CYCLE_DTYPE field or "error" (ref - meas).
_SERIES: tuple[tuple[str, float, str], ...] = (
    ("position_um/reference", 1e6, "position_ref_m"),
    ("position_um/measured", 1e6, "position_meas_m"),
    ("position_um/estimate", 1e6, "est_position_m"),
    ("error_um/tracking", 1e6, "error"),
    ("field_A_per_m/total", 1.0, "field_A_per_m"),
    ("field_A_per_m/u_star", 1.0, "u_star_A_per_m"),
    ("field_A_per_m/feedback", 1.0, "du_A_per_m"),
    ("current_A/command", 1.0, "current_cmd_A"),
    ("timing_us/lateness", 1e-3, "lateness_ns"),
    ("timing_us/compute", 1e-3, "compute_ns"),
)


@dataclass(frozen=True)
class RerunSpec:
    """Parsed live-view spec: ``kind`` in {'none', 'spawn', 'save', 'connect'}, ``arg``."""

    kind: str
    arg: str = ""


def parse_rerun_spec(spec: str) -> RerunSpec:
    """Parse ``'' | 'spawn' | 'save:PATH' | 'connect[:URL]'``; ValueError otherwise."""
    if not spec:
        return RerunSpec("none")
    kind, _, arg = spec.partition(":")
    if kind == "spawn" and not arg:
        return RerunSpec("spawn")
    if kind == "save" and arg:
        return RerunSpec("save", arg)
    if kind == "connect":
        return RerunSpec("connect", arg or DEFAULT_CONNECT_URL)
    raise ValueError(f"rerun spec {spec!r}: expected '', 'spawn', 'save:PATH' or 'connect[:URL]'")


def default_config_home() -> Path:
    """Private XDG config directory used for rerun inside the recorder process."""
    return Path(tempfile.gettempdir()) / "rtctl-rerun-config"


def analytics_off_env(config_home: Path) -> dict[str, str]:
    """Write a rerun config under ``config_home`` with analytics disabled.

    Returns the environment update (``XDG_CONFIG_HOME``) that makes rerun (SDK, CLI and a
    spawned viewer) read it. All fields must be present: rerun resets a config it cannot
    parse to the default, which has analytics *enabled*.
    """
    cfg = config_home / "rerun" / "analytics.json"
    cfg.parent.mkdir(parents=True, exist_ok=True)
    body = {
        "analytics_enabled": False,
        "analytics_id": uuid.uuid4().hex,
        "metadata": {},
        "config_file_path": str(cfg),
        "data_dir_path": str(config_home / "rerun" / "analytics-data"),
    }
    tmp = cfg.with_name(f"analytics.json.{os.getpid()}")
    tmp.write_text(json.dumps(body))
    os.replace(tmp, cfg)  # atomic: a concurrent reader never sees a partial file
    return {"XDG_CONFIG_HOME": str(config_home)}


def blueprint():
    """Layout: one time-series plot per group, stacked vertically."""
    import rerun.blueprint as rrb

    groups = dict.fromkeys(path.split("/")[0] for path, _, _ in _SERIES)
    return rrb.Blueprint(
        rrb.Vertical(*[rrb.TimeSeriesView(origin=f"/{g}", name=g) for g in groups]),
        collapse_panels=True,
    )


class LiveView:
    """A rerun recording stream fed with decimated cycle batches (recorder process only)."""

    def __init__(
        self,
        spec: RerunSpec,
        every: int,
        application_id: str = "rtctl",
        config_home: Path | None = None,
        send_period_s: float = 0.05,
    ) -> None:
        """Open the stream as ``spec`` says; raises on rerun errors (caller reports them).

        ``config_home`` holds the analytics-off rerun config (default
        ``default_config_home()``); it is left in place so a spawned viewer keeps reading it.
        """
        os.environ.update(analytics_off_env(config_home or default_config_home()))
        import rerun as rr

        self._rr = rr
        self.every = max(1, int(every))
        self.send_period_s = float(send_period_s)
        self._pending: list[np.ndarray] = []
        self._last_send = time.monotonic()
        self.rec = rr.RecordingStream(application_id)
        bp = blueprint()
        if spec.kind == "save":
            self.rec.save(spec.arg, default_blueprint=bp)
        elif spec.kind == "spawn":
            spawn_loopback_viewer(self.rec, bp)
        elif spec.kind == "connect":
            self.rec.connect_grpc(spec.arg, default_blueprint=bp)
        else:
            raise ValueError(f"no live view for spec kind {spec.kind!r}")

    def send(self, batch: np.ndarray) -> int:
        """Queue every ``every``-th record of a ``CYCLE_DTYPE`` batch; send the queue when
        ``send_period_s`` has passed since the last send. Returns rows sent now."""
        sel = batch[batch["cycle"] % self.every == 0]
        if len(sel):
            self._pending.append(sel)
        now = time.monotonic()
        if now - self._last_send < self.send_period_s:
            return 0
        self._last_send = now
        return self._send_pending()

    def _send_pending(self) -> int:
        if not self._pending:
            return 0
        sel = np.concatenate(self._pending)
        self._pending = []
        rr = self._rr
        times = [rr.TimeColumn("t", duration=sel["t_ns"].astype("timedelta64[ns]"))]
        for path, scale, source in _SERIES:
            if source == "error":
                values = (sel["position_ref_m"] - sel["position_meas_m"]) * scale
            else:
                values = sel[source].astype(np.float64) * scale
            self.rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=values))
        return len(sel)

    def close(self) -> None:
        """Send what is queued, flush and disconnect."""
        self._send_pending()
        self.rec.flush(timeout_sec=5.0)
        self.rec.disconnect()


def spawn_loopback_viewer(rec, blueprint, port: int = 9876) -> None:
    """Start a local rerun viewer bound to 127.0.0.1 (the CLI's default bind is every interface, and
    `rr.spawn` cannot pass `--bind`), then stream `rec` to it."""
    import rerun_bindings

    rerun_bindings.spawn(port=port, extra_args=["--bind", "127.0.0.1"])
    rec.connect_grpc(f"rerun+http://127.0.0.1:{port}/proxy", default_blueprint=blueprint)
