"""The `faults` list: fault models (`faults/`) on sets of directed links over windows of time.

A fault's own parameters are whatever its model takes: `faults.base.make` checks them, so a
new model needs no change here."""

from __future__ import annotations

import math
from typing import Any

from faults.base import LINK_KINDS, make
from faults.spec import FaultSpec
from protocol.scenario.errors import ScenarioError, shown
from protocol.scenario.limits import MAX_FAULTS
from protocol.scenario.reader import MappingReader, check_count, read_list

_PLACEMENT_KEYS = {"model", "kinds", "senders", "receivers", "start", "stop"}
"""Keys that say where and when a fault acts; every other key is a parameter of its model."""


def parse_faults(root: MappingReader, robot_ids: set[str]) -> tuple[FaultSpec, ...]:
    faults_raw = root.sequence("faults", [])
    check_count(len(faults_raw), MAX_FAULTS, "faults", "faults")
    return tuple(_parse_fault(f, f"faults[{i}]", robot_ids) for i, f in enumerate(faults_raw))


def _parse_fault(value: Any, path: str, robot_ids: set[str]) -> FaultSpec:
    n = MappingReader(value, path)
    model = n.string("model")
    # Network faults default to the links between processes that stand for radio links; the
    # sensing link stands for a robot's own sensors, so faults on it are asked for by name.
    default_kinds = ["sense"] if model == "sensor" else ["state", "cmd"]
    kinds = tuple(read_list(n.raw("kinds", default_kinds), n.sub("kinds")))
    for i, kind in enumerate(kinds):
        if kind not in LINK_KINDS:
            raise ScenarioError(f"{n.sub('kinds')}[{i}]", f"link kind {shown(kind)} is not one of "
                                f"{', '.join(LINK_KINDS)}")
        if model == "sensor" and kind != "sense":
            raise ScenarioError(f"{n.sub('kinds')}[{i}]", "the sensor fault acts on range "
                                "readings: only on 'sense' links")
    ends = {}
    for key in ("senders", "receivers"):
        names = tuple(read_list(n.raw(key, []), n.sub(key)))
        for i, name in enumerate(names):
            if name not in robot_ids and name != "world":
                raise ScenarioError(f"{n.sub(key)}[{i}]", f"{shown(name)} is neither a robot nor "
                                    "the world")
        ends[key] = names
    start = n.number("start", 0.0, non_negative=True)
    stop = n.number("stop", None)
    stop = math.inf if stop is None else stop
    if stop <= start:
        raise ScenarioError(n.sub("stop"), f"must be after start ({start:g}), got {stop:g}")
    params = {k: v for k, v in n.value.items() if k not in _PLACEMENT_KEYS}
    n.used.update(params)
    n.finish()
    try:
        make(model, **params)
    except ValueError as err:
        raise ScenarioError(path, str(err)) from None
    return FaultSpec(model, tuple(sorted(params.items())), kinds, ends["senders"],
                     ends["receivers"], start, stop)
