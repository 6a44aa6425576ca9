"""Corruption: bit flips in the encoded payload, which the decoder must reject (its CRC-32
catches every flip of up to 3 bits; `protocol.wire.messages`). The receiver counts the message as
rejected, so in lockstep a corrupted message is lost like a dropped one."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from faults.base import DELIVER, Delivery, Link, check_probability, register, uniform


@register
@dataclass(frozen=True)
class Corruption:
    name: ClassVar[str] = "corruption"
    probability: float = 0.0
    bits: int = 1
    """Bits flipped in a corrupted message."""
    seed: int = 0

    def __post_init__(self) -> None:
        check_probability("probability", self.probability)
        if self.bits < 1:
            raise ValueError(f"bits must be >= 1, got {self.bits}")

    def decide(self, link: Link, seq: int, step: int) -> Delivery:
        if uniform(self.seed, link, seq, "corrupt") >= self.probability:
            return DELIVER
        positions = {int(uniform(self.seed, link, seq, f"bit{b}") * (1 << 30))
                     for b in range(self.bits)}
        return Delivery(flip_bits=tuple(sorted(positions)))     # as `Delivery.combine` keeps them

    def horizon_steps(self, dt: float) -> int:
        return 0  # a corrupted message is lost, never late


def apply_flips(payload: bytes, positions: tuple[int, ...]) -> bytes:
    """Flip the given bit positions (modulo the payload's length in bits), each distinct bit
    once: positions that coincide must not cancel into an intact message."""
    if not payload or not positions:
        return payload
    data = bytearray(payload)
    for bit in {position % (8 * len(data)) for position in positions}:
        data[bit // 8] ^= 1 << (bit % 8)
    return bytes(data)
