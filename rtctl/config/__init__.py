"""Configuration: schema (dataclasses per TOML section) and loader."""

from rtctl.config.load import (
    FAULT_KINDS,
    ConfigError,
    config_from_dict,
    config_to_dict,
    config_to_toml,
    default_config,
    load_config,
    model_hash,
    parse_fault,
)
from rtctl.config.schema import CONTROLLERS, TABLE1_KEYS, Config

__all__ = [
    "CONTROLLERS", "Config", "ConfigError", "FAULT_KINDS", "TABLE1_KEYS", "config_from_dict",
    "config_to_dict", "config_to_toml", "default_config", "load_config", "model_hash",
    "parse_fault",
]
