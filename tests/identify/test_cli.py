"""`rtctl identify` on the command line: exit codes and one-line messages."""

from __future__ import annotations

from rtctl.cli import main


def test_a_missing_log_is_exit_65_with_the_path(tmp_path, capsys):
    assert main(["identify", "--log", str(tmp_path / "nothing"), "--quiet"]) == 65
    err = capsys.readouterr().err
    assert "no such controller log" in err and str(tmp_path / "nothing") in err


def test_bad_option_values_are_usage_errors(tmp_path, capsys):
    assert main(["identify", "--log", str(tmp_path), "--starts", "0", "--quiet"]) == 64
    assert "--starts" in capsys.readouterr().err


def test_an_impossible_envelope_is_a_configuration_error(tmp_path, capsys):
    code = main(["identify", "--set", "safety.envelope_min_m=-1e-6", "--log-dir",
                 str(tmp_path), "--quiet"])
    assert code == 78
    assert "envelope" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []              # nothing recorded
