"""What every fault model shares: links, delivery decisions, seeded pure randomness, a registry.

A fault applies at the receiving end of a directed link (robot -> robot `state`, world -> robot
`sense`, robot -> world `cmd`). Its decision for one message is a pure function of
(seed, link, message sequence number, step), so the receiving stage of every process and the in-process
engine can make exactly the same decisions, and a seeded run replays bit for bit. A fault that
needs more (`sees_message = True`) is also told the message's size and its own past decisions
on the link (`MessageView`): still the same in every engine, since the schedule decides each
link's messages in step order for it.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, fields
from collections.abc import Sequence
from typing import Any, ClassVar, Protocol

LINK_KINDS = ("state", "sense", "cmd")


@dataclass(frozen=True)
class Link:
    """A directed link, named by what travels on it and its two ends."""

    kind: str
    """`state` (robot -> robot), `sense` (world -> robot) or `cmd` (robot -> world)."""
    sender: str
    receiver: str
    _hash: int = field(init=False, repr=False, compare=False)
    """hash((kind, sender, receiver)), once: links key the fault schedule's cache, several
    lookups per link and step (a generated __hash__ is Python code run on every lookup)."""

    def __post_init__(self) -> None:
        if self.kind not in LINK_KINDS:
            raise ValueError(f"link kind {self.kind!r} is not one of {', '.join(LINK_KINDS)}")
        object.__setattr__(self, "_hash", hash((self.kind, self.sender, self.receiver)))

    def __hash__(self) -> int:
        return self._hash

    def __reduce__(self) -> tuple[type, tuple[str, str, str]]:
        # string hashes differ between processes: rebuilt, not copied
        return Link, (self.kind, self.sender, self.receiver)


@dataclass(frozen=True)
class Delivery:
    """What the receiving end does with one message. The default delivers it untouched."""

    drop: bool = False
    delay_s: float = 0.0
    """Extra latency [s] (realtime)."""
    delay_steps: int = 0
    """Extra latency in whole steps (lockstep)."""
    copies: int = 1
    """How many times it arrives (the receiver must apply it once)."""
    flip_bits: tuple[int, ...] = ()
    """Bit positions (in the encoded payload, modulo its length) flipped in transit."""
    velocity_age_steps: int = 0
    """Stale neighbour velocity: use the velocity from this many steps before (state links)."""
    sensor_noise: tuple[float, float] = (0.0, 0.0)
    """Extra noise [m] added to the sensed obstacle offset (sense links)."""
    sensor_dropout: bool = False
    """The range reading is lost: nothing is sensed (sense links)."""

    def combine(self, other: "Delivery") -> "Delivery":
        """Two faults on one link: the message suffers both."""
        if other == DELIVER:        # (most decisions: a cheap equality of two tuples)
            return self
        if self == DELIVER:
            return other
        return Delivery(self.drop or other.drop, self.delay_s + other.delay_s,
                        self.delay_steps + other.delay_steps, max(self.copies, other.copies),
                        tuple(sorted(set(self.flip_bits) | set(other.flip_bits))),
                        max(self.velocity_age_steps, other.velocity_age_steps),
                        (self.sensor_noise[0] + other.sensor_noise[0],
                         self.sensor_noise[1] + other.sensor_noise[1]),
                        self.sensor_dropout or other.sensor_dropout)


DELIVER = Delivery()


def uniform(seed: int, link: Link, seq: int, salt: str) -> float:
    """A uniform number in [0, 1) that depends only on its arguments (BLAKE2b, 53 bits)."""
    key = f"{seed}|{link.kind}|{link.sender}|{link.receiver}|{seq}|{salt}".encode()
    bits = int.from_bytes(hashlib.blake2b(key, digest_size=8).digest(), "little") >> 11
    return bits / float(1 << 53)


def normal(seed: int, link: Link, seq: int, salt: str) -> float:
    """A standard normal number from two `uniform`s (Box-Muller)."""
    u1 = 1.0 - uniform(seed, link, seq, salt + "/1")      # in (0, 1], so log is finite
    u2 = uniform(seed, link, seq, salt + "/2")
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@dataclass(frozen=True)
class MessageView:
    """What a fault with `sees_message = True` is told of a message besides its link."""

    size: int
    """Its size on the wire [bytes]: the encoded message with its tag and checksum, as a message
    of the link's kind from its sender is (the same figure in every engine)."""
    past: Sequence[tuple[int, Delivery]]
    """This fault's decisions on the link's earlier messages in its window: (step, decision),
    in step order, one a step (read only: the schedule's own record)."""


class Fault(Protocol):
    name: ClassVar[str]
    seed: int
    sees_message: ClassVar[bool]
    """Whether `decide` takes the message's `MessageView` (False for most: `register` sets it)."""

    def decide(self, link: Link, seq: int, step: int) -> Delivery:
        """The decision for the message of `step` (a fault with `sees_message = True` takes a
        fourth argument, its `MessageView`)."""
        ...

    def horizon_steps(self, dt: float) -> int:
        """The most whole steps this fault can hold a message back in lockstep at step `dt`
        [s] (0: it delivers on time or not at all). A receiver looks back this far for
        messages still on their way, so it must not be too small."""
        ...


REGISTRY: dict[str, type] = {}


def register(cls: type) -> type:
    """Class decorator: make a fault model available by its `name`. A model declares its own
    horizon (`horizon_steps`), so the schedule needs no formula per model."""
    if cls.name in REGISTRY:
        raise ValueError(f"fault {cls.name!r} registered twice")
    if not callable(getattr(cls, "horizon_steps", None)):
        raise TypeError(f"fault {cls.name!r} declares no horizon_steps(dt)")
    if not hasattr(cls, "sees_message"):
        cls.sees_message = False
    REGISTRY[cls.name] = cls
    return cls


def parameter_names(name: str) -> set[str]:
    """The parameters a registered fault model takes."""
    return {f.name for f in fields(REGISTRY[name])}


def make(name: str, **params: Any) -> Fault:
    """Build a registered fault from its name and parameters, with clear errors."""
    if name not in REGISTRY:
        raise ValueError(f"unknown fault {name!r}; known: {', '.join(sorted(REGISTRY))}")
    cls = REGISTRY[name]
    known = parameter_names(name)
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f"fault {name!r}: unknown parameter {unknown[0]!r} "
                         f"(known: {', '.join(sorted(known))})")
    try:
        return cls(**params)
    except TypeError as err:
        raise ValueError(f"fault {name!r}: {err}") from None


def check_probability(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value}")


def check_non_negative(name: str, value: float) -> None:
    if not value >= 0.0:
        raise ValueError(f"{name} must be >= 0, got {value}")
