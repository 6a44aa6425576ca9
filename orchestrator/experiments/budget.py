"""Fault schedules as data, and the budget a search draws them from.

A schedule is a tuple of `FaultOp`s: one fault model (a network fault of `faults/` or a process
fault of the nemesis), its targets, its window [start, stop) of sim time and one magnitude in
the model's own unit. `as_experiment_entries` turns it into an experiment file's `faults:` and
`process_events:` as they are written by hand, so a schedule found by `fleet search` reruns
with `fleet experiment` and `fleet run` unchanged.

A `Budget` bounds what a search may draw: the models (each with a magnitude range inside the
model's own, `MODELS`), at most `max_operations` operations, windows inside [t_a, t_b], the
robots an operation may target (and whether it may target all of them at once). It is read
from an experiment's `search.budget` with errors naming the key (`BudgetError`).

The search's optimizer sees a schedule through a fixed-dimension encoding (`encode` /
`decode`): per slot i of K, `s{i}.enabled` (categorical), `s{i}.model` (categorical),
`s{i}.start` and `s{i}.length` [s] (floats), `s{i}.magnitude` (a float in [0, 1] mapped onto
the chosen model's range) and `s{i}.target` (categorical: a robot, or `*` for every robot).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from typing import Any

ALL = "*"
"""A target that stands for every robot the budget allows (network models only)."""


@dataclass(frozen=True)
class Model:
    """How one kind of operation is written in an experiment file."""

    name: str
    parameter: str | None
    """The scenario parameter the magnitude sets (None: the model has no magnitude)."""
    low: float
    high: float
    """The magnitude's range for this model, in its unit."""
    unit: str
    integer: bool = False
    fixed: tuple[tuple[str, Any], ...] = ()
    """Parameters written as they are (the fault model's own name, kinds)."""
    process: bool = False
    """A process fault (nemesis events), not a network fault."""


MODELS: dict[str, Model] = {m.name: m for m in (
    Model("loss", "probability", 0.0, 1.0, "probability", fixed=(("kinds", ["state"]),)),
    Model("bursty_loss", "p", 0.0, 1.0, "probability (good -> bad)",
          fixed=(("r", 0.25), ("kinds", ["state"]))),
    Model("latency", "latency_ms", 0.0, 5000.0, "ms", fixed=(("kinds", ["state"]),)),
    Model("duplication", "probability", 0.0, 1.0, "probability", fixed=(("kinds", ["state"]),)),
    Model("reordering", "probability", 0.0, 1.0, "probability",
          fixed=(("hold_steps", 4), ("kinds", ["state"]))),
    Model("stale_velocity", "steps", 0.0, 400.0, "steps", integer=True),
    Model("partition", None, 0.0, 0.0, ""),
    Model("sensing_loss", "probability", 0.0, 1.0, "probability",
          fixed=(("model", "loss"), ("kinds", ["sense"]))),
    Model("sensor_noise", "noise_std_m", 0.0, 1.0, "m", fixed=(("kinds", ["sense"]),
                                                                ("model", "sensor"))),
    Model("freeze", None, 0.0, 0.0, "", process=True),
    Model("kill", None, 0.0, 0.0, "", process=True),
    Model("restart", None, 0.0, 0.0, "", process=True),
)}
"""The models a schedule may use, by name. `kill` kills the robot at the window's start for
good; `restart` kills it at the start and restarts it at the stop; `freeze` freezes it at the
start and thaws it at the stop; `partition` cuts the targets off from the other robots."""


class BudgetError(ValueError):
    """A budget that cannot be used: `key` is its key path (under `search.budget`)."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(f"{key}: {reason}")
        self.key = key
        self.reason = reason


@dataclass(frozen=True)
class FaultOp:
    """One typed fault operation of a schedule."""

    model: str
    start: float
    """[s]"""
    stop: float
    """[s]"""
    magnitude: float | None
    """In the model's unit (`MODELS[model].unit`); None for a model without one."""
    targets: tuple[str, ...]
    """Robot ids (a network fault: the receivers; a partition: the group cut off)."""

    def as_dict(self) -> dict[str, Any]:
        return {"model": self.model, "start": self.start, "stop": self.stop,
                "magnitude": self.magnitude, "targets": list(self.targets)}


Schedule = tuple[FaultOp, ...]


def schedule_json(schedule: Schedule) -> str:
    return json.dumps([op.as_dict() for op in schedule])


def schedule_from_json(text: str) -> Schedule:
    return tuple(FaultOp(d["model"], float(d["start"]), float(d["stop"]), d["magnitude"],
                         tuple(d["targets"])) for d in json.loads(text))


@dataclass(frozen=True)
class Budget:
    models: tuple[tuple[str, float, float], ...]
    """(model, lowest magnitude, highest magnitude) the search may draw."""
    max_operations: int
    t_a: float
    t_b: float
    """Every window lies inside [t_a, t_b] [s]."""
    robots: tuple[str, ...]
    """The robots an operation may target."""
    all_robots: bool = True
    """Whether a network fault may target every robot at once (`*`)."""
    min_length: float = 0.5
    """The shortest window [s] (the shrinker shortens no further)."""
    links: tuple[str, ...] = ()
    """Directed links a network fault may target alone, each `SENDER>RECEIVER` (the messages
    SENDER sends RECEIVER: its state, or for `cmd` kinds its commands)."""

    def range_of(self, model: str) -> tuple[float, float]:
        for name, low, high in self.models:
            if name == model:
                return low, high
        raise KeyError(model)

    @property
    def targets(self) -> tuple[str, ...]:
        return ((ALL,) if self.all_robots else ()) + self.robots + self.links


LINK = ">"
"""What joins a link target's sender and receiver (`r3>r5`)."""


def is_link(target: str) -> bool:
    return LINK in target


def on_links(model: str) -> bool:
    """Whether a model acts on the messages between two robots (a link target means something
    to it): not a process fault, a partition (of groups) or a sensing fault (the world's)."""
    return not MODELS[model].process and model not in ("partition", "sensing_loss",
                                                        "sensor_noise")


def parse_budget(data: Any, robots: list[str], duration: float) -> Budget:
    """`search.budget` of an experiment file, for a scenario with these robots and duration;
    a BudgetError naming the key for anything it cannot use."""
    if not isinstance(data, dict):
        raise BudgetError("budget", "expected a mapping (models, max_operations, window, ...)")
    known = {"models", "max_operations", "window", "robots", "all_robots", "min_length",
             "links"}
    for key in data:
        if key not in known:
            raise BudgetError(f"budget.{key}", f"unknown key (known: {', '.join(sorted(known))})")
    models = _parse_models(data.get("models"))
    k = data.get("max_operations", 3)
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise BudgetError("budget.max_operations", f"must be an integer >= 1 (a budget that "
                          f"allows no operation allows nothing), got {k!r}")
    window = data.get("window", [0.0, duration])
    if (not isinstance(window, list) or len(window) != 2
            or not all(_number(v) for v in window)):
        raise BudgetError("budget.window", f"expected [t_a, t_b] in seconds, got {window!r}")
    t_a, t_b = float(window[0]), float(window[1])
    if not 0.0 <= t_a < t_b <= duration:
        raise BudgetError("budget.window", f"[{t_a:g}, {t_b:g}] must satisfy 0 <= t_a < t_b <= "
                          f"the scenario's duration ({duration:g} s)")
    min_length = data.get("min_length", 0.5)
    if not _number(min_length) or not 0.0 < float(min_length) <= t_b - t_a:
        raise BudgetError("budget.min_length", f"must be in (0, t_b - t_a = {t_b - t_a:g}] s, "
                          f"got {min_length!r}")
    chosen = data.get("robots", robots)
    if not isinstance(chosen, list) or not chosen:
        raise BudgetError("budget.robots", "expected a non-empty list of robot ids (a budget "
                          "with no robot to target allows nothing)")
    for i, robot in enumerate(chosen):
        if robot not in robots:
            raise BudgetError(f"budget.robots[{i}]", f"{robot!r} is not a robot of the scenario "
                              f"({', '.join(robots)})")
    all_robots = data.get("all_robots", True)
    if not isinstance(all_robots, bool):
        raise BudgetError("budget.all_robots", f"must be true or false, got {all_robots!r}")
    return Budget(models, k, t_a, t_b, tuple(chosen), all_robots, float(min_length),
                  _links(data.get("links", []), robots))


def _links(data: Any, robots: list[str]) -> tuple[str, ...]:
    """`budget.links`: [[SENDER, RECEIVER], ...], two different robots of the scenario."""
    if not isinstance(data, list):
        raise BudgetError("budget.links", f"expected a list of [sender, receiver] pairs, got "
                          f"{data!r}")
    out = []
    for i, pair in enumerate(data):
        if not (isinstance(pair, list) and len(pair) == 2 and all(r in robots for r in pair)
                and pair[0] != pair[1]):
            raise BudgetError(f"budget.links[{i}]", f"expected [sender, receiver], two "
                              f"different robots of the scenario, got {pair!r}")
        out.append(f"{pair[0]}{LINK}{pair[1]}")
    return tuple(out)


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _parse_models(data: Any) -> tuple[tuple[str, float, float], ...]:
    if not isinstance(data, dict) or not data:
        raise BudgetError("budget.models", "expected a non-empty mapping of model -> magnitude "
                          f"range [low, high] (or null); known models: {', '.join(MODELS)}")
    out = []
    for name, bounds in data.items():
        key = f"budget.models.{name}"
        if name not in MODELS:
            raise BudgetError(key, f"unknown model (known: {', '.join(MODELS)})")
        model = MODELS[name]
        if model.parameter is None:
            if bounds is not None:
                raise BudgetError(key, f"{name} has no magnitude: give null, got {bounds!r}")
            out.append((name, 0.0, 0.0))
            continue
        if bounds is None:
            bounds = [model.low, model.high]
        if not isinstance(bounds, list) or len(bounds) != 2 or not all(map(_number, bounds)):
            raise BudgetError(key, f"expected a magnitude range [low, high] in {model.unit}, "
                              f"got {bounds!r}")
        low, high = float(bounds[0]), float(bounds[1])
        if not model.low <= low <= high <= model.high:
            raise BudgetError(key, f"[{low:g}, {high:g}] is outside {name}'s range "
                              f"[{model.low:g}, {model.high:g}] ({model.parameter}, "
                              f"{model.unit}) or not low <= high")
        if low == high == 0.0 or high <= 0.0:
            raise BudgetError(key, f"[{low:g}, {high:g}]: a magnitude of 0 at most does nothing "
                              "(a budget that allows nothing)")
        out.append((name, low, high))
    return tuple(out)


# --- a schedule as an experiment's faults and process events -------------------------------

def as_experiment_entries(schedule: Schedule, robots: list[str]
                          ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(faults, process_events) as an experiment file writes them. Process events come out in
    time order, as the scenario requires them per robot."""
    faults, events = [], []
    for op in schedule:
        model = MODELS[op.model]
        window = {"start": round(op.start, 4), "stop": round(op.stop, 4)}
        if model.process:
            for robot in op.targets:
                events += _process_events(op, robot)
            continue
        entry: dict[str, Any] = {"model": op.model}
        entry.update(dict(model.fixed))
        if model.parameter is not None:
            assert op.magnitude is not None
            entry[model.parameter] = int(round(op.magnitude)) if model.integer \
                else round(float(op.magnitude), 6)
        if op.model == "partition":
            rest = [r for r in robots if r not in op.targets]
            entry["groups"] = [list(op.targets), rest] if rest else [[r] for r in op.targets]
        elif len(op.targets) == 1 and is_link(op.targets[0]):
            sender, receiver = op.targets[0].split(LINK)
            entry["senders"], entry["receivers"] = [sender], [receiver]
        else:
            entry["receivers"] = list(op.targets)
        faults.append({**entry, **window})
    events.sort(key=lambda e: e["at"])
    return faults, events


def _process_events(op: FaultOp, robot: str) -> list[dict[str, Any]]:
    start, stop = round(op.start, 4), round(op.stop, 4)
    if op.model == "kill":
        return [{"action": "kill", "robot": robot, "at": start}]
    first, second = ("kill", "restart") if op.model == "restart" else ("freeze", "thaw")
    return [{"action": first, "robot": robot, "at": start},
            {"action": second, "robot": robot, "at": stop}]


def feasible(schedule: Schedule) -> Schedule:
    """The schedule without the process operations that would overlap an earlier one on the
    same robot (the nemesis takes a robot's events in order: a kill before its restart, a
    freeze before its thaw, nothing between them)."""
    busy: dict[str, list[tuple[float, float]]] = {}
    kept = []
    for op in schedule:
        if not MODELS[op.model].process:
            kept.append(op)
            continue
        stop = math.inf if op.model == "kill" else op.stop
        if any(not (stop <= a or op.start >= b) for r in op.targets for a, b in busy.get(r, [])):
            continue
        for r in op.targets:
            busy.setdefault(r, []).append((op.start, stop))
        kept.append(op)
    return tuple(kept)


# --- the optimizer's fixed-dimension encoding ------------------------------------------------

def search_space(budget: Budget) -> dict[str, Any]:
    """Optuna distributions of every parameter of the encoding, by name."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution
    space: dict[str, Any] = {}
    for i in range(budget.max_operations):
        space[f"s{i}.enabled"] = CategoricalDistribution([False, True])
        space[f"s{i}.model"] = CategoricalDistribution([m for m, _, _ in budget.models])
        space[f"s{i}.start"] = FloatDistribution(budget.t_a, budget.t_b - budget.min_length)
        space[f"s{i}.length"] = FloatDistribution(budget.min_length, budget.t_b - budget.t_a)
        space[f"s{i}.magnitude"] = FloatDistribution(0.0, 1.0)
        space[f"s{i}.target"] = CategoricalDistribution(list(budget.targets))
    return space


def decode(params: dict[str, Any], budget: Budget) -> Schedule:
    """The schedule a point of the encoding stands for: the enabled slots, each window cut at
    t_b, each magnitude mapped onto its model's range of the budget; a process operation that
    targets `*` is left out (a process fault hits one robot), and so is a link target of a
    model that does not act on the links between robots (`on_links`), as is one that overlaps
    an earlier process operation on its robot (`feasible`)."""
    ops = []
    for i in range(budget.max_operations):
        if not params[f"s{i}.enabled"]:
            continue
        name = params[f"s{i}.model"]
        model = MODELS[name]
        target = params[f"s{i}.target"]
        if (model.process and target == ALL) or (is_link(target) and not on_links(name)):
            continue
        start = float(params[f"s{i}.start"])
        stop = min(budget.t_b, start + float(params[f"s{i}.length"]))
        magnitude = None
        if model.parameter is not None:
            low, high = budget.range_of(name)
            magnitude = low + float(params[f"s{i}.magnitude"]) * (high - low)
            if model.integer:
                magnitude = float(round(magnitude))
        targets = budget.robots if target == ALL else (target,)
        ops.append(FaultOp(name, start, stop, magnitude, tuple(targets)))
    return feasible(tuple(ops))


def encode(schedule: Schedule, budget: Budget) -> dict[str, Any]:
    """A point of the encoding that decodes to `schedule` (the unused slots disabled)."""
    if len(schedule) > budget.max_operations:
        raise ValueError(f"{len(schedule)} operations: the budget allows "
                         f"{budget.max_operations}")
    params: dict[str, Any] = {}
    for i in range(budget.max_operations):
        op = schedule[i] if i < len(schedule) else None
        first = budget.models[0][0]
        params[f"s{i}.enabled"] = op is not None
        params[f"s{i}.model"] = op.model if op else first
        params[f"s{i}.start"] = op.start if op else budget.t_a
        params[f"s{i}.length"] = (op.stop - op.start) if op else budget.min_length
        unit = 0.0
        if op is not None and op.magnitude is not None:
            low, high = budget.range_of(op.model)
            unit = (op.magnitude - low) / (high - low) if high > low else 0.0
        params[f"s{i}.magnitude"] = unit
        whole = op is not None and set(op.targets) == set(budget.robots) and budget.all_robots
        params[f"s{i}.target"] = ALL if whole or op is None else op.targets[0]
    return params


def weaker(op: FaultOp, budget: Budget, halvings: int = 4) -> list[FaultOp]:
    """The one-step weakenings of an operation the shrinker tries, strongest change first:
    a window half as long (keeping its start, then keeping its stop), a magnitude halfway down
    to the budget's lowest, one robot of several. A part is weakened no further once it is
    within 1/2**halvings of its range from the bottom (the window: at the budget's shortest),
    so a shrink ends after a few steps per part."""
    out = []
    length = op.stop - op.start
    if length > budget.min_length * 1.0001:
        half = max(budget.min_length, length / 2.0)
        out += [replace(op, stop=op.start + half), replace(op, start=op.stop - half)]
    if op.magnitude is not None:
        low, high = budget.range_of(op.model)
        lowered = low + (op.magnitude - low) / 2.0
        if MODELS[op.model].integer:
            lowered = float(math.floor(lowered))
        if op.magnitude - low > (high - low) / 2 ** halvings and lowered < op.magnitude:
            out.append(replace(op, magnitude=lowered))
    if len(op.targets) > 1:
        out += [replace(op, targets=(robot,)) for robot in op.targets]
    return out
