"""rerun interop: spec parsing, analytics off, and rerun's own MCAP importer on our files."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rtctl.recording.live import analytics_off_env, parse_rerun_spec
from rtctl.recording.writer import McapLogWriter, SessionInfo, WriterConfig, session_metadata
from tests.recording.helpers import random_cycles


def _rerun_cli() -> str | None:
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else shutil.which("rerun")


needs_cli = pytest.mark.skipif(_rerun_cli() is None, reason="rerun CLI not installed")


def test_parse_rerun_spec():
    assert parse_rerun_spec("").kind == "none"
    assert parse_rerun_spec("spawn").kind == "spawn"
    assert parse_rerun_spec("save:/tmp/x.rrd").arg == "/tmp/x.rrd"
    assert parse_rerun_spec("connect").arg == "rerun+http://127.0.0.1:9876/proxy"
    url = "rerun+http://127.0.0.1:9999/proxy"
    assert parse_rerun_spec(f"connect:{url}").arg == url
    for bad in ("save:", "spawn:now", "viewer"):
        with pytest.raises(ValueError):
            parse_rerun_spec(bad)


@needs_cli
def test_analytics_config_is_read_as_disabled(tmp_path):
    env = {**os.environ, **analytics_off_env(tmp_path)}
    out = subprocess.run(
        [_rerun_cli(), "analytics", "config"], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0 and '"analytics_enabled": false' in out.stdout


@needs_cli
def test_rerun_imports_our_mcap_as_typed_protobuf(tmp_path):
    path = tmp_path / "run.mcap"
    w = McapLogWriter(WriterConfig(path=path), session_metadata(SessionInfo(), "t0"))
    w.write_cycles(random_cycles(200, seed=30))
    w.close()
    rrd = tmp_path / "run.rrd"
    convert = [_rerun_cli(), "mcap", "convert", str(path), "-d", "protobuf"]
    subprocess.run([*convert, "--disable-raw-fallback", "-o", str(rrd)], check=True, timeout=60)
    printed = subprocess.run(
        [_rerun_cli(), "rrd", "print", "-vv", str(rrd)], capture_output=True, text=True, timeout=60
    ).stdout
    assert 'Struct("t_ns": non-null Int64, "cycle": non-null Int64' in printed
    assert '"position_meas_m": non-null Float64' in printed
