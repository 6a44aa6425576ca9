"""Reading a scenario file and applying `--set key.path=value` overrides."""

from __future__ import annotations

import codecs
import gc
import re
from pathlib import Path
from typing import Any

import yaml

from protocol.scenario.errors import ScenarioError
from protocol.scenario.parse import parse_scenario
from protocol.scenario.spec import Scenario


def apply_override(data: dict[str, Any], assignment: str, source: str) -> None:
    """Set one `key.path=value` in the raw mapping. The value is read as YAML (`0.05`, `true`,
    `[1, 2]`, `exact`). List items are addressed by index (`robots.0.pose`) or, for robots, by
    id (`robots.r2.pose`). Unknown keys are left for the validator to name."""
    if "=" not in assignment:
        raise ScenarioError("", f"--set {assignment!r}: expected key.path=value", source)
    path, _, text = assignment.partition("=")
    keys = [k for k in path.strip().split(".")]
    if not path.strip() or any(not k for k in keys):
        raise ScenarioError("", f"--set {assignment!r}: empty key in the path", source)
    try:
        value = read_yaml(text)
    except yaml.YAMLError as err:
        raise ScenarioError(path, f"--set value {text!r} is not valid YAML ({err})",
                            source) from None
    node: Any = data
    for depth, key in enumerate(keys):
        last = depth == len(keys) - 1
        where = ".".join(keys[: depth + 1])
        if isinstance(node, list):
            index = _list_index(node, key)
            if index is None:
                raise ScenarioError(where, f"--set: no list item {key!r} here "
                                    f"(use an index 0..{len(node) - 1} or a robot id)", source)
            if last:
                node[index] = value
            else:
                node = node[index]
        elif isinstance(node, dict):
            if last:
                node[key] = value
            else:
                node = node.setdefault(key, {})
        else:
            raise ScenarioError(where, f"--set: cannot descend into a {type(node).__name__}",
                                source)


def _list_index(items: list[Any], key: str) -> int | None:
    if key.isdigit():
        return int(key) if int(key) < len(items) else None
    for i, item in enumerate(items):
        if isinstance(item, dict) and item.get("id") == key:
            return i
    return None


MAX_FILE_BYTES = 64 * 1024 * 1024
"""A scenario file larger than this is refused before it is read (a ring of 10^5 robots with
full-precision poses is about 15 MB of YAML)."""

class _Loader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """libyaml's safe loader where PyYAML has it (about ten times faster on large fleets),
    reading `1e-6` as the number it is: PyYAML follows YAML 1.1, where a float needs a dot
    (`1.0e-6`), so `exact_tolerance: 1e-6` would otherwise be the string '1e-6'."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def read_yaml(text: str) -> Any:
    """One YAML document (PyYAML's errors pass through), numbers as a user means them."""
    return yaml.load(text, Loader=_Loader)


def decode_text(raw: bytes, source: str) -> str:
    """UTF-8 text of a file's bytes (a UTF-8 byte-order mark is dropped); anything else is a
    `ScenarioError` saying where the first bad byte is."""
    skipped = len(codecs.BOM_UTF8) if raw.startswith(codecs.BOM_UTF8) else 0
    try:
        return raw[skipped:].decode("utf-8")
    except UnicodeDecodeError as err:
        offset = skipped + err.start
        line = raw.count(b"\n", 0, offset) + 1
        hint = ""
        if raw.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
            hint = " (it starts with a UTF-16 byte-order mark; save it as UTF-8)"
        elif b"\0" in raw[:4096]:
            hint = " (it looks like a binary file)"
        raise ScenarioError("", f"not UTF-8 text: byte 0x{raw[offset]:02x} at offset {offset} "
                            f"(line {line}){hint}", source) from None


def parse_yaml(text: str, source: str) -> Any:
    """The YAML document in `text`; PyYAML's refusals become a one-line `ScenarioError`."""
    collecting = gc.isenabled()
    # A large fleet is a million small lists and dicts that all live on; the cyclic collector
    # would walk them again and again while they are built (a third of the load time).
    gc.disable()
    try:
        return read_yaml(text)
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = err.problem or err.context or "malformed"
        raise ScenarioError("", f"not valid YAML{where}: {problem}", source) from None
    except yaml.reader.ReaderError as err:
        code = err.character if isinstance(err.character, int) else ord(err.character)
        line = text.count("\n", 0, err.position) + 1
        column = err.position - text.rfind("\n", 0, err.position)
        raise ScenarioError("", f"not valid YAML at line {line}, column {column}: character "
                            f"#x{code:04x} is not allowed ({err.reason})", source) from None
    except yaml.YAMLError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ScenarioError("", f"not valid YAML: {first}", source) from None
    except RecursionError:
        raise ScenarioError("", "not valid YAML: nested too deeply", source) from None
    finally:
        if collecting:
            gc.enable()


_remembered: dict[str, tuple[bytes, Scenario]] = {}
"""`remember_scenario`: path -> the file's bytes and what they parsed to."""


def remember_scenario(path: str | Path) -> None:
    """Parse `path` now; from then on `load_scenario(path)` (without overrides) returns that
    result while the file's bytes are the same. The robot launcher does this once before it
    forks its robots, which would each parse the same file (24 ms for 100 robots)."""
    source = str(path)
    raw = _read(path, source)
    if source not in _remembered or _remembered[source][0] != raw:
        _remembered[source] = (raw, _parse(raw, (), source))


def load_scenario(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Read, override and validate a scenario file; every failure is a `ScenarioError`."""
    source = str(path)
    raw = _read(path, source)
    remembered = _remembered.get(source)
    if not overrides and remembered is not None and remembered[0] == raw:
        return remembered[1]
    return _parse(raw, overrides, source)


def _read(path: str | Path, source: str) -> bytes:
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as err:
        raise ScenarioError("", f"cannot read the file ({err.strerror})", source) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError("", f"the file is larger than {MAX_FILE_BYTES // (1024 * 1024)} MiB "
                            "(the limit of this program)", source)
    return raw


def _parse(raw: bytes, overrides: list[str] | tuple[str, ...], source: str) -> Scenario:
    data = parse_yaml(decode_text(raw, source), source)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError("", f"the top level must be a mapping, got {type(data).__name__}",
                            source)
    for assignment in overrides:
        apply_override(data, assignment, source)
    return parse_scenario(data, source)
