"""Reading a scenario file and applying `--set key.path=value` overrides."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from protocol.scenario import Scenario, ScenarioError, parse_scenario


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
        value = yaml.safe_load(text)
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


def load_scenario(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Read, override and validate a scenario file; every failure is a `ScenarioError`."""
    source = str(path)
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise ScenarioError("", f"cannot read the file ({err.strerror})", source) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ScenarioError("", f"not valid YAML{where}: {getattr(err, 'problem', err)}",
                            source) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError("", f"the top level must be a mapping, got {type(data).__name__}",
                            source)
    for assignment in overrides:
        apply_override(data, assignment, source)
    return parse_scenario(data, source)
