"""The learning design's refusal: a setting that would diverge or cannot be used."""

from __future__ import annotations

from rtctl.config import ConfigError


class LearningError(ConfigError):
    """A learning setting that would diverge or cannot be used (exit code 78)."""
