"""The error every config check raises: its message starts with the key."""

from __future__ import annotations


class ConfigError(ValueError):
    """An invalid configuration value; the message starts with the key."""


def require(ok: bool, key: str, msg: str) -> None:
    """Raise `ConfigError` ``key: msg`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"{key}: {msg}")
