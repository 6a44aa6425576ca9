"""Reading plain data (from YAML or the wire) with key paths, for the section parsers.

Every check raises a `ScenarioError` naming the key path (`graph.edges[2]`, `sensing.beams`),
and a `MappingReader` remembers which keys were read, so `finish` can name the first key nobody
asked for: a misspelt key is an error, not a silently ignored setting."""

from __future__ import annotations

import math
from typing import Any, Mapping

from protocol.scenario.errors import ScenarioError, shown
from protocol.scenario.spec import Vec2


class MappingReader:
    """A mapping being read, remembering its key path and which keys were consumed."""

    def __init__(self, value: Any, path: str, known: frozenset[str] | None = None) -> None:
        """`known`: every key this mapping may have, where the parser lists them (a missing
        key is then named with a misspelling among the others)."""
        if not isinstance(value, Mapping):
            raise ScenarioError(path, f"expected a mapping, got {type_name(value)}")
        self.value = value
        self.path = path
        self.known = known
        self.used: set[str] = set()

    def sub(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.value

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.value:
            if default is ...:
                # only a key that is not a valid one of its own (the reader must know them)
                strays = [] if self.known is None else [
                    k for k in self.value if isinstance(k, str) and k not in self.known]
                close = _closest(key, strays)
                hint = f" (is {shown(close)} meant to be it?)" if close else ""
                raise ScenarioError(self.sub(key), f"missing required key{hint}")
            return default
        return self.value[key]

    def number(self, key: str, default: Any = ..., *, positive: bool = False,
               non_negative: bool = False) -> float:
        value = self.raw(key, default)
        if value is None and default is None:
            return value  # an optional number left unset
        return read_number(value, self.sub(key), positive=positive, non_negative=non_negative)

    def integer(self, key: str, default: Any = ..., *, minimum: int | None = None,
                maximum: int | None = None) -> int:
        value = self.raw(key, default)
        path = self.sub(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(path, f"expected an integer, got {type_name(value)}")
        if minimum is not None and value < minimum:
            raise ScenarioError(path, f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise ScenarioError(path, f"must be <= {maximum} (the limit of this program), "
                                f"got {value}")
        return value

    def string(self, key: str, default: Any = ..., choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(key, default)
        path = self.sub(key)
        if not isinstance(value, str):
            raise ScenarioError(path, f"expected a string, got {type_name(value)}")
        if choices is not None and value not in choices:
            raise ScenarioError(path, f"must be one of {', '.join(choices)}; got {shown(value)}")
        return value

    def vec2(self, key: str, default: Any = ...) -> Vec2:
        value = self.raw(key, default)
        return read_vector(value, self.sub(key), 2)  # type: ignore[return-value]

    def sequence(self, key: str, default: Any = ...) -> list[Any]:
        return read_list(self.raw(key, default), self.sub(key))

    def node(self, key: str, default_empty: bool = True) -> "MappingReader":
        value = self.raw(key, {} if default_empty else ...)
        return MappingReader(value, self.sub(key))

    def finish(self) -> None:
        unknown = [k for k in self.value if k not in self.used]
        if unknown:
            key = unknown[0]
            known = sorted(self.used)
            close = _closest(str(key), known)
            hint = f"did you mean {close!r}? " if close else ""
            raise ScenarioError(self.sub(str(key)), f"unknown key ({hint}known here: "
                                f"{', '.join(known)})")


def _closest(key: str, candidates: list[str]) -> str | None:
    """The candidate a misspelt key most likely meant (difflib's ratio of at least 0.75)."""
    import difflib
    if len(key) > 200:
        return None
    close = difflib.get_close_matches(key, candidates, n=1, cutoff=0.75)
    return close[0] if close else None


def type_name(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def read_number(value: Any, path: str, *, positive: bool = False,
                non_negative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(path, f"expected a number, got {type_name(value)} {shown(value)}")
    try:
        value = float(value)
    except OverflowError:           # an integer beyond the floats
        raise ScenarioError(path, f"must be a finite number, got {shown(value)}") from None
    if not math.isfinite(value):
        raise ScenarioError(path, f"must be a finite number, got {value}")
    if positive and value <= 0:
        raise ScenarioError(path, f"must be > 0, got {value:g}")
    if non_negative and value < 0:
        raise ScenarioError(path, f"must be >= 0, got {value:g}")
    return value


def read_vector(value: Any, path: str, n: int) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ScenarioError(path, f"expected a list of {n} numbers, got {shown(value)}")
    return tuple(read_number(v, f"{path}[{i}]") for i, v in enumerate(value))


def read_list(value: Any, path: str) -> list[Any]:
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(path, f"expected a list, got {type_name(value)}")
    return list(value)


def check_count(count: int, limit: int, path: str, what: str) -> None:
    if count > limit:
        raise ScenarioError(path, f"{count} {what}; at most {limit} (the limit of this program)")


def some(items: list[str], sep: str = ", ", shown: int = 10) -> str:
    """The first `shown` items joined, and how many more (messages stay one readable line)."""
    more = f"{sep}... ({len(items) - shown} more)" if len(items) > shown else ""
    return sep.join(items[:shown]) + more
