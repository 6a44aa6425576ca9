"""A message's size on the wire, by its link, as the faults that see their message are told
it (a bandwidth cap): the same figure in every robot process, the world and the in-process
engine, which encodes nothing.

The size is that of a message of the link's kind from its sender, encoded as the wire does
(msgpack, authentication tag, CRC-32), with its integers at their widest for the run (the
last step) and its lists as long as they usually are (a command reports each neighbour's link;
a sensing names no lost robot). A real message differs by a few bytes at most (a small step
number encodes shorter); what matters is that every engine uses the same number."""

from __future__ import annotations

from collections.abc import Callable

from faults.base import Link
from faults.schedule import FaultSchedule
from protocol.scenario.spec import Scenario
from protocol.wire.messages import Command, Sense, State, encode

_NO_KEY = bytes(32)
"""Any key: the tag's size does not depend on it."""


def message_size(s: Scenario, link: Link) -> int:
    """The size on the wire [bytes] of a message on `link` (`state`, `sense` or `cmd`)."""
    step = s.steps
    seq = step * max(1, s.controller.exact_max_rounds)
    if link.kind == "state":
        msg: State | Sense | Command = State(link.sender, seq, 0.0, step, 1, (0.0, 0.0),
                                             (0.0, 0.0), 0.0)
    elif link.kind == "sense":
        msg = Sense(link.sender, seq, 0.0, step, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0), False, 0.0,
                    False, [])
    else:
        links = [0.0] * len(s.neighbours(link.sender))
        msg = Command(link.sender, seq, 0.0, step, 1, 0.0, 0.0, (0.0, 0.0), 0.0, 0.0,
                      (0.0, 0.0), links, links)
    return len(encode(msg, _NO_KEY, link.kind))


def message_sizes(s: Scenario) -> Callable[[Link], int]:
    """`message_size` by link, each computed once."""
    known: dict[Link, int] = {}

    def size(link: Link) -> int:
        if link not in known:
            known[link] = message_size(s, link)
        return known[link]
    return size


def fault_schedule(s: Scenario) -> FaultSchedule:
    """The scenario's fault schedule, with the messages' sizes: what every engine builds."""
    return FaultSchedule.from_scenario(s, message_sizes(s))
