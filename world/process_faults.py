"""Process faults as the world lands them: it asks the orchestrator's nemesis for each planned
event, keeps a lost robot's body under the loss policy (`protocol.rules.membership`), records
the losses, rejoins and a disconnected graph, and in lockstep waits at the event's step until
it has happened."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from protocol.rules.membership import STOP, LossPolicy, Membership, is_leaving
from protocol.rules.steps import step_of
from protocol.scenario.connectivity import graph_components
from protocol.scenario.spec import ProcessEvent, Scenario
from protocol.session.transport import Transport
from protocol.wire import keys
from protocol.wire.messages import NemesisOp
from world.clock import STALL_TIMEOUT_S, RunAborted


def live_components(s: Scenario, lost: set[str]) -> list[list[str]]:
    """Connected components of the communication graph without the lost robots."""
    return graph_components([r for r in s.robot_ids if r not in lost], s.edges)


class ProcessFaults:
    """Who is counted out of each step, and the nemesis' events that change it."""

    def __init__(self, s: Scenario, run: str, transport: Transport, blocking: bool) -> None:
        self.scenario = s
        self.run = run
        self.transport = transport
        self.blocking = blocking
        self.ids = s.robot_ids
        self.index = {rid: i for i, rid in enumerate(self.ids)}
        self.members = Membership(LossPolicy.from_scenario(s))
        self.events: list[dict[str, Any]] = []
        self.thaws = [0] * len(self.ids)
        """Per robot, the thaws asked for since its process started (a restart begins anew):
        the session its `keys.rejoined` token must name."""
        self.nemesis_pub: Any = None    # declared at the first request (`_ask`)

    def lose(self, i: int, k: int, last_command: Callable[[], tuple[float, float]],
             why: str | None = None) -> None:
        """Go on without robot i from step k: its body stays (an obstacle for the others), the
        loss policy drives it (from `last_command()`, the newest delivered), and its
        neighbours leave it out (it is in the sensings' `lost`). `why`: what the world saw
        of it (its body silent, a foreign publisher), when it was not its process."""
        self.members.lose(i, k, last_command() if k > 0 else STOP)
        self.events.append({"step": k, "t": k * self.scenario.dt, "event": "robot_lost",
                            "robot": self.ids[i], **({"why": why} if why else {})})
        print(f"world: {self.ids[i]} lost at step {k}", flush=True)
        components = live_components(self.scenario, {self.ids[j] for j in self.members.since})
        if len(components) > 1:
            self.events.append({"step": k, "event": "graph_disconnected",
                                "components": components})
            print(f"world: the communication graph is disconnected: "
                  f"{'; '.join('{' + ', '.join(c) + '}' for c in components)}", flush=True)

    def rejoin(self, i: int, k: int) -> None:
        self.members.rejoin(i)
        self.events.append({"step": k, "t": k * self.scenario.dt, "event": "robot_rejoined",
                            "robot": self.ids[i]})
        print(f"world: {self.ids[i]} rejoined at step {k}", flush=True)

    def land(self, k: int, wait: bool, happened: Callable[[str, int], bool],
             take_one: Callable[[], None]) -> None:
        """The events due at step k, asked of the nemesis. With `wait` (lockstep) until each
        has `happened(action, i)`, taking the world's messages meanwhile (`take_one`), so the
        fault lands exactly at this step; without (realtime) it goes on: a loss is noticed
        through liveliness (at once for a kill, when the lease runs out for a freeze) and a
        robot let back on its ready token."""
        for event in self.scenario.process_events:
            if step_of(event.at, self.scenario.dt) != k:
                continue
            i = self.index[event.robot]
            leaving = is_leaving(event.action)
            if wait and not self.members.changes(event.action, i):
                continue
            if event.action == "thaw":
                self.thaws[i] += 1
            elif event.action == "restart":
                self.thaws[i] = 0
            self._ask(k, event)
            if wait:
                deadline = time.monotonic() + STALL_TIMEOUT_S
                while not happened(event.action, i):
                    if time.monotonic() > deadline:
                        raise RunAborted(_not_happened(k, event))
                    take_one()
                if not leaving:
                    self.rejoin(i, k)

    def _ask(self, k: int, event: ProcessEvent) -> None:
        """A typed request on the nemesis key, naming the event by its index in the scenario
        (the orchestrator carries out only a scheduled event, once). The publisher is declared
        at the first request: a run without process events never declares it."""
        if self.nemesis_pub is None:
            self.nemesis_pub = self.transport.publisher(keys.nemesis(self.run), self.blocking)
        index = next(i for i, e in enumerate(self.scenario.process_events) if e is event)
        self.nemesis_pub.put(NemesisOp(keys.WORLD, self.nemesis_pub.next_seq(), self.transport.now(), k,
                                       index, event.action, event.robot))


def _not_happened(k: int, event: ProcessEvent) -> str:
    hint = (" (a frozen robot is noticed when its Zenoh lease runs out: is the lease of "
            "--zenoh-config longer than that?)" if event.action == "freeze" else "")
    return (f"step {k}: {event.action} {event.robot} was asked for but did not happen in "
            f"{STALL_TIMEOUT_S:.0f} s{hint}")
