"""Message loss: independent (Bernoulli) or bursty (Gilbert-Elliott)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from faults.base import DELIVER, Delivery, Link, check_probability, register, uniform

DROP = Delivery(drop=True)


@register
@dataclass(frozen=True)
class BernoulliLoss:
    name: ClassVar[str] = "loss"
    probability: float = 0.0
    """Each message is lost with this probability, independently."""
    seed: int = 0

    def __post_init__(self) -> None:
        check_probability("probability", self.probability)

    def decide(self, link: Link, seq: int, step: int) -> Delivery:
        return DROP if uniform(self.seed, link, seq, "loss") < self.probability else DELIVER

    def horizon_steps(self, dt: float) -> int:
        return 0  # drops, never delays


@register
@dataclass(frozen=True)
class GilbertElliottLoss:
    """Two-state Markov loss: a good state (loss `loss_good`) and a bad one (loss `loss_bad`).
    Per message the chain goes good -> bad with probability p and bad -> good with r, so bursts
    in the bad state last 1/r messages on average and the stationary loss with the defaults is
    p / (p + r). The state at message n replays the chain from message 0 (cached per link), so a
    decision is still a pure function of (seed, link, n)."""

    name: ClassVar[str] = "bursty_loss"
    p: float = 0.05
    r: float = 0.5
    loss_good: float = 0.0
    loss_bad: float = 1.0
    seed: int = 0
    _states: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("p", "r", "loss_good", "loss_bad"):
            check_probability(name, getattr(self, name))

    def bad(self, link: Link, seq: int) -> bool:
        states = self._states.setdefault(link, [False])   # message 0 starts in the good state
        while len(states) <= seq:
            n = len(states)
            u = uniform(self.seed, link, n, "ge-state")
            states.append(u >= self.r if states[-1] else u < self.p)
        return states[seq]

    def decide(self, link: Link, seq: int, step: int) -> Delivery:
        loss = self.loss_bad if self.bad(link, seq) else self.loss_good
        return DROP if uniform(self.seed, link, seq, "ge-loss") < loss else DELIVER

    def horizon_steps(self, dt: float) -> int:
        return 0  # drops, never delays
