"""The one error a scenario that cannot be run raises, naming where it came from and the key."""

from __future__ import annotations

from typing import Any

MAX_MESSAGE_CHARS = 1000
"""A message longer than this is cut (its start names the key and the problem)."""


def shown(value: Any, limit: int = 60) -> str:
    """`value` as an error message quotes it: a short prefix of a long string, the first few
    items of a long list or mapping, with how long it was (a hostile file's 50 MB name or a
    list of millions of numbers is never echoed whole, nor rendered whole first)."""
    if isinstance(value, str):
        if len(value) <= limit:
            return repr(value)
        return f"{value[:limit]!r}... ({len(value)} characters)"
    if isinstance(value, (list, tuple)):
        head = ", ".join(shown(v, 20) for v in value[:4])
        more = f", ... ({len(value)} items)" if len(value) > 4 else ""
        return f"[{head}{more}]"
    if isinstance(value, dict):
        items = list(value.items())[:3]
        head = ", ".join(f"{shown(k, 20)}: {shown(v, 20)}" for k, v in items)
        more = f", ... ({len(value)} keys)" if len(value) > 3 else ""
        return f"{{{head}{more}}}"
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 200:
        return f"an integer of {value.bit_length()} bits"
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _bounded(message: str) -> str:
    if len(message) <= MAX_MESSAGE_CHARS:
        return message
    return f"{message[:MAX_MESSAGE_CHARS]}... ({len(message)} characters in all)"


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the source and the key path (each
    bounded in length, the whole too)."""

    def __init__(self, key_path: str, message: str, source: str = "<scenario>") -> None:
        self.key_path = key_path if len(key_path) <= 200 else shown(key_path, 200)
        self.reason = message
        self.source = source
        super().__init__(_bounded(f"{source}: {self.key_path}: {message}" if key_path
                                  else f"{source}: {message}"))

    def with_source(self, source: str) -> "ScenarioError":
        return ScenarioError(self.key_path, self.reason, source)
