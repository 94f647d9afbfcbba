"""The README's configuration reference is the schema's, rendered."""

from pathlib import Path

from rtctl.config.reference import render_config_reference

README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_holds_the_current_configuration_reference():
    text = README.read_text()
    assert render_config_reference() in text, (
        "README's configuration reference is stale: regenerate it from "
        "`python -m rtctl.config.reference`")


def test_reference_lists_every_key_with_its_default():
    ref = render_config_reference()
    for key in ("`kL`", "`chi_m`", "`force_law`", "`rate_hz`", "`mismatch`", "`faults`",
                "`max_field_A_per_m`"):
        assert key in ref
    assert "`2000`" in ref and '`"quadratic"`' in ref
