"""Reading a scenario file and applying `--set key.path=value` overrides."""

from __future__ import annotations

import codecs
import gc
import os
import re
import secrets
import stat
from pathlib import Path
from typing import Any

import yaml

from protocol.scenario.errors import ScenarioError, shown
from protocol.scenario.parse import parse_scenario
from protocol.scenario.spec import Scenario


def apply_override(data: dict[str, Any], assignment: str,
                   source: str) -> tuple[str, str | None]:
    """Set one `key.path=value` in the raw mapping. The value is read as YAML (`0.05`, `true`,
    `[1, 2]`, `exact`). List items are addressed by index (`robots.0.pose`) or, for robots, by
    id (`robots.r2.pose`). Unknown keys are left for the validator to name. Returns the key
    path set, as the validator names it (`robots[0].pose`), and the path of the first key it
    made that the file did not have (or None): so that an error about what a `--set` wrote
    names the `--set`, not the file."""
    if "=" not in assignment:
        raise ScenarioError("", f"--set {shown(assignment)}: expected key.path=value", source)
    path, _, text = assignment.partition("=")
    keys = [k for k in path.strip().split(".")]
    if not path.strip() or any(not k for k in keys):
        raise ScenarioError("", f"--set {shown(assignment)}: empty key in the path", source)
    try:
        value = read_yaml(text)
    except yaml.YAMLError as err:
        raise ScenarioError(path, f"--set value {shown(text)} is not valid YAML "
                            f"({yaml_problem(err)})", source) from None
    node: Any = data
    made: str | None = None
    reader_path = ""                 # the path in the validator's notation
    for depth, key in enumerate(keys):
        last = depth == len(keys) - 1
        where = ".".join(keys[: depth + 1])
        if isinstance(node, list):
            index = _list_index(node, key)
            if index is None:
                raise ScenarioError(where, f"--set: no list item {shown(key)} here "
                                    f"(use an index 0..{len(node) - 1} or a robot id)", source)
            reader_path += f"[{index}]"
            if last:
                node[index] = value
            else:
                node = node[index]
        elif isinstance(node, dict):
            reader_path += f".{key}" if reader_path else key
            if made is None and key not in node:
                made = reader_path
            if last:
                node[key] = value
            else:
                node = node.setdefault(key, {})
        else:
            raise ScenarioError(where, f"--set: cannot descend into a {type(node).__name__}",
                                source)
    return reader_path, made


def yaml_problem(err: yaml.YAMLError) -> str:
    """What PyYAML found wrong, on one line (its message goes on with the text's context)."""
    problem = getattr(err, "problem", None) or getattr(err, "context", None)
    return str(problem) if problem else (str(err).strip().splitlines() or ["malformed"])[0]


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


MAX_ALIAS_EXPANSION = 100_000
"""How many nodes YAML aliases (`*name`) may add to a document when expanded: a few blocks
reused are far below; a "billion laughs" (nine aliases of nine aliases of ...) far above."""
MAX_INTEGER_DIGITS = 50
"""An integer written with more digits than this is refused (no setting needs one; Python
would refuse one of 4300 with a traceback)."""


def _refuse(node: yaml.Node, problem: str) -> yaml.constructor.ConstructorError:
    return yaml.constructor.ConstructorError(None, None, problem, node.start_mark)


def _construct_int(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> int:
    # the digits after a sign and a base prefix, in any base YAML 1.1 reads (0x, 0o, 0b,
    # sexagesimal 1:30): what grows with the value
    digits = len(node.value.lstrip("+-").removeprefix("0x").removeprefix("0o")
                 .removeprefix("0b").replace("_", "").replace(":", ""))
    if digits > MAX_INTEGER_DIGITS:
        raise _refuse(node, f"an integer of {digits} digits (at most {MAX_INTEGER_DIGITS})")
    return yaml.constructor.SafeConstructor.construct_yaml_int(loader, node)


_MERGE = "tag:yaml.org,2002:merge"


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode,
                       deep: bool = False) -> dict[Any, Any]:
    """As PyYAML's, but a key written twice in one mapping is an error naming both lines (PyYAML
    keeps the last silently); keys merged in with `<<` may be overridden, as YAML says."""
    if isinstance(node, yaml.MappingNode):
        first: dict[str, yaml.Node] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE or not isinstance(key_node, yaml.ScalarNode):
                continue
            earlier = first.setdefault(key_node.value, key_node)
            if earlier is not key_node:
                raise _refuse(key_node, f"duplicate key {shown(key_node.value)} (also at line "
                                        f"{earlier.start_mark.line + 1})")
    return yaml.constructor.SafeConstructor.construct_mapping(loader, node, deep)


_Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)
_Loader.construct_mapping = _construct_mapping  # type: ignore[method-assign]


def check_alias_expansion(root: yaml.Node) -> None:
    """Refuse a document whose aliases would expand it by more than MAX_ALIAS_EXPANSION nodes,
    or that contains itself through an alias, before anything is built from it: the node
    graph shares an aliased node, so its expanded size is counted, not made."""
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, children_done = stack.pop()
        key = id(node)
        if children_done:
            on_path.discard(key)
            size[key] = 1 + sum(size[id(c)] for c in _children(node))
            continue
        if key in size:
            continue
        if key in on_path:
            raise _refuse(node, "an alias refers to a node that contains it")
        on_path.add(key)
        stack.append((node, True))
        for child in _children(node):
            if id(child) in on_path:
                raise _refuse(child, "an alias refers to a node that contains it")
            if id(child) not in size:
                stack.append((child, False))
    expanded = size[id(root)]
    if expanded > len(size) + MAX_ALIAS_EXPANSION:
        raise _refuse(root, f"its aliases would expand it to {expanded} nodes from the "
                            f"{len(size)} written (at most {MAX_ALIAS_EXPANSION} more)")


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.SequenceNode):
        return node.value
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    return []


def read_yaml(text: str) -> Any:
    """One YAML document (PyYAML's errors pass through), numbers as a user means them; a key
    given twice, an integer of more than MAX_INTEGER_DIGITS digits and aliases that expand
    the document beyond MAX_ALIAS_EXPANSION nodes (or into itself) are refused as a PyYAML
    `ConstructorError` with the line, before any of it is built.

    A long run of robot or edge lines in the form `fleet generate` writes is read by a pattern
    instead of PyYAML's constructor (most of a large fleet's load time): only lines whose every
    value YAML reads the same way (plain decimal numbers, names that are no YAML word), and the
    result is used only if each run was an item list where it stood; else, or on any error,
    the whole text goes through PyYAML."""
    bulk = _bulk_runs(text)
    if bulk is not None:
        shortened, runs = bulk
        expected = len(runs)
        try:
            document = _read_yaml_document(shortened)
        except yaml.YAMLError:
            document = None
        if document is not None and _put_back(document, runs) == expected:
            return document
    return _read_yaml_document(text)


_NUMBER = r"-?(?:0|[1-9][0-9]{0,19})(?:\.[0-9]+)?(?:[eE][-+]?[0-9]{1,3})?"
_NAME = r"[A-Za-z_][A-Za-z0-9_]{0,63}"
_ROBOT_LINE = re.compile(rf"( *)- \{{id: ({_NAME}), pose: \[({_NUMBER}), ({_NUMBER}), "
                         rf"({_NUMBER})\], z: \[({_NUMBER}), ({_NUMBER})\]\}}")
_EDGE_LINE = re.compile(rf"( *)- \[({_NAME}), ({_NAME})(?:, ({_NUMBER}))?\]")
_YAML_WORDS = {"yes", "no", "true", "false", "on", "off", "null", "y", "n"}
"""Plain words YAML 1.1 reads as booleans or null (in any case): never read by pattern."""
BULK_LINES = 64
"""Runs shorter than this go through PyYAML (nothing to gain)."""


def _number(text: str) -> int | float:
    return float(text) if any(c in text for c in ".eE") else int(text)


def _bulk_item(line: str) -> tuple[str, Any] | None:
    """(indent, the item) of a robot or edge line read by pattern, else None."""
    found = _ROBOT_LINE.fullmatch(line)
    if found:
        name = found.group(2)
        if name.lower() in _YAML_WORDS:
            return None
        x, y, theta, zx, zy = (_number(v) for v in found.groups()[2:])
        return found.group(1), {"id": name, "pose": [x, y, theta], "z": [zx, zy]}
    found = _EDGE_LINE.fullmatch(line)
    if found and not {found.group(2).lower(), found.group(3).lower()} & _YAML_WORDS:
        weight = [] if found.group(4) is None else [_number(found.group(4))]
        return found.group(1), [found.group(2), found.group(3), *weight]
    return None


def _bulk_runs(text: str) -> tuple[str, dict[str, list[Any]]] | None:
    """The text with each long run of pattern-read lines (same indent) replaced by one item, a
    unique placeholder, and as many empty lines (line numbers stay), and the runs' items by
    placeholder; None when there is no such run."""
    if text.count("\n") < BULK_LINES:
        return None
    lines = text.split("\n")
    token = f"__bulk_{secrets.token_hex(8)}"
    runs: dict[str, list[Any]] = {}
    k = 0
    while k < len(lines):
        first = _bulk_item(lines[k]) if lines[k].lstrip().startswith("- ") else None
        if first is None:
            k += 1
            continue
        indent, items, end = first[0], [first[1]], k + 1
        while end < len(lines):
            item = _bulk_item(lines[end])
            if item is None or item[0] != indent:
                break
            items.append(item[1])
            end += 1
        if len(items) >= BULK_LINES:
            placeholder = f"{token}_{len(runs)}"
            runs[placeholder] = items
            lines[k:end] = [f"{indent}- {placeholder}"] + [""] * (end - k - 1)
        k = end
    return ("\n".join(lines), runs) if runs else None


def _put_back(document: Any, runs: dict[str, list[Any]]) -> int:
    """Each list that is just one placeholder replaced by its run's items; how many were."""
    done = 0
    stack = [document]
    while stack:
        node = stack.pop()
        children = node.values() if isinstance(node, dict) else node if isinstance(
            node, list) else ()
        for child in children:
            if isinstance(child, list) and len(child) == 1 and isinstance(child[0], str) \
                    and child[0] in runs:
                child[:] = runs.pop(child[0])
                done += 1
            elif isinstance(child, (dict, list)):
                stack.append(child)
    return done


def _read_yaml_document(text: str) -> Any:
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if "*" in text:                 # no alias without one: large fleets skip the walk
            check_alias_expansion(node)
        return loader.construct_document(node)
    finally:
        loader.dispose()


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
    return read_input_file(path, source, MAX_FILE_BYTES)


def read_input_file(path: str | Path, source: str, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most `max_bytes`; a device, FIFO, socket or folder
    (`/dev/zero`, `/dev/stdin`, a named pipe no one writes to) is refused before anything is
    read from it (opened without blocking, so a FIFO cannot hang the open), and so is a larger
    file. Every failure is a one-line `ScenarioError`."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as err:
        raise ScenarioError("", f"cannot read the file ({err.strerror})", source) from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        what = "a folder" if stat.S_ISDIR(mode) else "not a regular file (a device, pipe " \
            "or socket)"
        raise ScenarioError("", f"{what}: give a scenario file", source)
    with os.fdopen(fd, "rb") as f:
        try:
            raw = f.read(max_bytes + 1)
        except OSError as err:
            raise ScenarioError("", f"cannot read the file ({err.strerror})", source) from None
    if len(raw) > max_bytes:
        raise ScenarioError("", f"the file is larger than {max_bytes // (1024 * 1024)} MiB "
                            "(the limit of this program)", source)
    return raw


def _parse(raw: bytes, overrides: list[str] | tuple[str, ...], source: str) -> Scenario:
    data = parse_yaml(decode_text(raw, source), source)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError("", f"the top level must be a mapping, got {type(data).__name__}",
                            source)
    written = []
    for assignment in overrides:
        written.append((*apply_override(data, assignment, source), assignment))
    try:
        return parse_scenario(data, source)
    except ScenarioError as err:
        for path, made, assignment in reversed(written):   # the last one set wins
            # the value it set, or the key it made that the file lacks and what is under it
            if err.key_path == path or (made is not None and (
                    err.key_path == made or err.key_path.startswith((made + ".", made + "[")))):
                raise ScenarioError(err.key_path, f"{err.reason} (from --set "
                                    f"{shown(assignment)})", source) from None
        raise
