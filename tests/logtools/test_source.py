"""Opening logs: kind detection, session folders, cut files and bad inputs."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from mcap.writer import Writer

from rtctl.logtools.source import CONTROLLER, SESSION, TRUTH, LogNotFound, detect_kind, load_log
from rtctl.recording.reader import read_cycles
from rtctl.recording.scan import LogError
from rtctl.recording.writer import McapLogWriter, SessionInfo, WriterConfig, session_metadata
from tests.logtools.helpers import truncate
from tests.recording.helpers import random_cycles


def test_kinds_come_from_the_channels_not_the_names(session, tmp_path):
    folder = session[0]
    renamed = tmp_path / "renamed.mcap"
    renamed.write_bytes((folder / "truth.mcap").read_bytes())
    assert detect_kind(folder / "controller.mcap") == CONTROLLER
    assert detect_kind(renamed) == TRUTH


def test_session_folder_holds_both_logs(session):
    log = load_log(session[0])
    assert log.kind == SESSION and log.complete
    assert log.cycles.size == session[1]["cycles"]
    assert log.truth.size > log.cycles.size        # several substeps per cycle
    assert [f.kind for f in log.files] == [CONTROLLER, TRUTH]
    assert "config" in log.meta


def test_folder_with_one_log_opens_as_that_log(session, tmp_path):
    (tmp_path / "truth.mcap").write_bytes((session[0] / "truth.mcap").read_bytes())
    log = load_log(tmp_path)
    assert log.kind == TRUTH and log.cycles.size == 0 and log.path == tmp_path / "truth.mcap"


def test_cut_controller_log_opens_with_its_readable_prefix(cut_session, session):
    log = load_log(cut_session)
    full = read_cycles(session[0] / "controller.mcap").cycles
    assert not log.complete
    ctrl = log.files[0]
    assert not ctrl.complete and ctrl.readable_bytes < ctrl.size_bytes and ctrl.error
    assert 0 < log.cycles.size < full.size
    assert log.cycles.tobytes() == full[:log.cycles.size].tobytes()   # NaN-safe, exact


def _foreign_mcap(path):
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        ch = w.register_channel("/camera", "json", sid)
        w.add_message(ch, 1, b"{}", 1)
        w.finish()


@pytest.mark.parametrize("content, message", [
    (b"", "empty file"),
    (b"hello, not a log\n", "not an MCAP file"),
    (None, "not an rtctl log"),                  # random bytes after the magic
    ("foreign", r"/camera.*not an rtctl log"),
])
def test_bad_files_raise_log_error_naming_the_path(tmp_path, content, message):
    path = tmp_path / "bad.mcap"
    if content is None:
        rng = np.random.default_rng(7)
        path.write_bytes(b"\x89MCAP0\r\n" + rng.bytes(5000))
    elif content == "foreign":
        _foreign_mcap(path)
    else:
        path.write_bytes(content)
    with pytest.raises(LogError, match=message) as err:
        load_log(path)
    assert str(path) in str(err.value) and not isinstance(err.value, LogNotFound)


def test_missing_paths_and_empty_folders_are_not_found(tmp_path):
    with pytest.raises(LogNotFound, match="no such file"):
        load_log(tmp_path / "nope.mcap")
    with pytest.raises(LogNotFound, match="not a session folder"):
        load_log(tmp_path)


def test_rotation_segments_open_as_one_controller_log(tmp_path):
    cycles = random_cycles(6000, seed=21)
    w = McapLogWriter(WriterConfig(path=tmp_path / "run.mcap", max_file_bytes=64 * 1024),
                      session_metadata(SessionInfo(), "t0"))
    for i in range(0, cycles.size, 500):
        w.write_cycles(cycles[i:i + 500])
        w.flush()
    w.close()
    log = load_log(tmp_path / "run.mcap")
    assert len(log.files) >= 3 and log.files[1].path.name == "run-0001.mcap"
    assert log.kind == CONTROLLER and log.complete
    assert log.cycles.tobytes() == cycles.tobytes()


def test_session_with_a_cut_truth_log(session, tmp_path):
    """The truth log holds its only chunk at the end: cut, it has its channel and no record."""
    folder = tmp_path / "s"
    shutil.copytree(session[0], folder)
    truncate(folder / "truth.mcap", 0.5)
    log = load_log(folder)
    assert log.kind == SESSION and not log.complete and log.files[0].complete
    assert not log.files[1].complete and log.truth.size == 0
    assert log.cycles.size == session[1]["cycles"]
