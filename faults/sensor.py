"""Sensor faults on `sense` links: extra range noise and dropout of readings."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from faults.base import DELIVER, Delivery, Link, check_non_negative, check_probability
from faults.base import normal, register, uniform


@register
@dataclass(frozen=True)
class SensorFault:
    name: ClassVar[str] = "sensor"
    noise_std_m: float = 0.0
    """Extra Gaussian noise on each coordinate of the sensed obstacle offset [m]."""
    dropout_probability: float = 0.0
    """A reading is lost (nothing sensed) with this probability."""
    seed: int = 0

    def __post_init__(self) -> None:
        check_non_negative("noise_std_m", self.noise_std_m)
        check_probability("dropout_probability", self.dropout_probability)

    def decide(self, link: Link, seq: int, step: int) -> Delivery:
        if link.kind != "sense":
            return DELIVER
        dropout = uniform(self.seed, link, seq, "dropout") < self.dropout_probability
        noise = (self.noise_std_m * normal(self.seed, link, seq, "nx"),
                 self.noise_std_m * normal(self.seed, link, seq, "ny"))
        return Delivery(sensor_noise=noise, sensor_dropout=dropout)

    def horizon_steps(self, dt: float) -> int:
        return 0  # changes the reading, not when it arrives


def faulty_reading(d: Delivery, obstacle: tuple[float, float], inside: bool,
                   valid: bool) -> tuple[tuple[float, float], bool, bool]:
    """What the robot reads from a range reading that suffered `d`: the offset plus the extra
    noise, or nothing at all (not valid, not inside) on a dropout."""
    if d.sensor_dropout:
        return obstacle, False, False
    return (obstacle[0] + d.sensor_noise[0], obstacle[1] + d.sensor_noise[1]), inside, valid
