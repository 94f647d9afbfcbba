"""A polar part is checked at config load (rtctl.config.checks.check_cross): a bad profile
file is refused with its file:line and reason (exit 78) by every command; the machining
part's lobes/harmonics rule does not apply; a Fourier section keeps a Nyquist rule."""

import math

import pytest

from rtctl.cli import main
from rtctl.config import ConfigError, load_config
from rtctl.config.profile_file import ProfileError


def _polar(path, *sets):
    return load_config(sets=['reference.kind="polar"', f'reference.profile_file="{path}"',
                             *sets])


def _csv(path, rows):
    path.write_text("angle_deg,radius_um\n" + "".join(f"{a},{r}\n" for a, r in rows))
    return path


GOOD = [(a, 25.0 * (1 - math.cos(math.radians(2 * a)))) for a in range(0, 360, 10)]


def test_a_bad_profile_file_is_refused_at_load_with_its_line(tmp_path):
    # the row one revolution on repeats a different value: not periodic (line 38)
    bad = _csv(tmp_path / "bad.csv", GOOD + [(360, 7.0)])
    with pytest.raises(ProfileError, match=r"bad\.csv:38: section 1 is not periodic") as e:
        _polar(bad)
    assert isinstance(e.value, ConfigError) and e.value.exit_code == 78
    nan = _csv(tmp_path / "nan.csv", GOOD[:5] + [(50, "nan")] + GOOD[6:])
    with pytest.raises(ProfileError, match=r"nan\.csv:7: radius_um = 'nan' is not finite"):
        _polar(nan)
    with pytest.raises(ProfileError, match=r"missing\.csv: no such file"):
        _polar(tmp_path / "missing.csv")
    with pytest.raises(ProfileError, match="profile_file is empty"):
        load_config(sets=['reference.kind="polar"'])


def test_too_steep_for_the_slew_limit_is_refused_at_load(tmp_path):
    good = _csv(tmp_path / "oval.csv", GOOD)
    assert _polar(good).reference.kind == "polar"
    with pytest.raises(ProfileError, match=r"oval\.csv:\d+: section 1 is too steep.*"
                                           r"slew_limit_A_per_s"):
        _polar(good, "actuator.slew_limit_A_per_s=50")


def test_the_machining_lobe_rule_does_not_apply_to_a_polar_part(tmp_path):
    good = _csv(tmp_path / "oval.csv", GOOD)
    # 64 lobes and a 3rd harmonic at 3000 rpm: 9.6 kHz, far above Nyquist for machining
    sets = ["reference.lobes=64", "reference.harmonics=[[3, 0.1, 0.0]]"]
    with pytest.raises(ConfigError, match="reference.lobes = 64"):
        load_config(sets=sets)
    assert _polar(good, *sets).reference.lobes == 64


@pytest.mark.parametrize("rate_hz, rpm", [(2000.0, 3000.0), (1000.0, 600.0),
                                          (1500.0, 6000.0), (2000.0, 2950.0)])
def test_a_fourier_section_keeps_a_nyquist_rule(tmp_path, rate_hz, rpm):
    """Refused iff its highest order n gives n · rpm / 60 >= rate / 2, the highest order in
    any section (0.05 um amplitude: far from the slew limit)."""
    n_edge = rate_hz / 2 / (rpm / 60.0)             # the order at Nyquist (may be fractional)
    sets = [f"loop.rate_hz={rate_hz}", f"reference.rpm={rpm}", "reference.rpm_band=0"]
    for n in sorted({1, int(n_edge) - 1, int(n_edge), int(n_edge) + 1} - {0}):
        p = tmp_path / f"h{n}.toml"
        p.write_text('units = "um"\n[[section]]\nmean = 0.1\nharmonics = [[1, -0.05, 0.0]]\n'
                     f'[[section]]\nz_m = 0.01\nmean = 0.1\nharmonics = [[{n}, 0.05, 0.3]]\n')
        if n * rpm / 60.0 >= rate_hz / 2:
            with pytest.raises(ProfileError, match=rf"h{n}\.toml: section 2's highest "
                                                   rf"harmonic {n} .*loop.rate_hz / 2"):
                _polar(p, *sets)
        else:
            assert _polar(p, *sets).loop.rate_hz == rate_hz


@pytest.mark.parametrize("command", [["config", "show"], ["sim"],
                                     ["design", "--out", "{tmp}/x.schedule", "--quiet"]])
def test_every_command_refuses_it_with_exit_78(tmp_path, capsys, command):
    bad = _csv(tmp_path / "bad.csv", GOOD + [(360, 7.0)])
    args = [a.replace("{tmp}", str(tmp_path)) for a in command]
    code = main([*args, "--set", 'reference.kind="polar"',
                 "--set", f'reference.profile_file="{bad}"'])
    assert code == 78
    assert "bad.csv:38" in capsys.readouterr().err
    assert not (tmp_path / "x.schedule").exists()
