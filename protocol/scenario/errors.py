"""The one error a scenario that cannot be run raises, naming where it came from and the key."""

from __future__ import annotations


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the source and the key path."""

    def __init__(self, key_path: str, message: str, source: str = "<scenario>") -> None:
        self.key_path = key_path
        self.reason = message
        self.source = source
        super().__init__(f"{source}: {key_path}: {message}" if key_path else f"{source}: {message}")

    def with_source(self, source: str) -> "ScenarioError":
        return ScenarioError(self.key_path, self.reason, source)
