"""The configuration's one error type (its own module so every checker can raise it)."""

from __future__ import annotations


class ConfigError(ValueError):
    """Invalid configuration; the message says which key, what value, what is allowed."""

    exit_code = 78
