"""What a backend that owns the robots' bodies says of a step's poses (`Measured`), shared by
the world's own unicycles (`world.bodies`) and robots over ROS 2 (`ros2.bodies`)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Measured:
    """What a backend says of step k's poses."""

    stale: set[int] = field(default_factory=set)
    """Robots with no pose new enough for this step: no sensing goes to them."""
    silent: set[int] = field(default_factory=set)
    """Robots whose bodies have said nothing for so long that they are lost."""
    back: set[int] = field(default_factory=set)
    """Realtime: robots counted out whose bodies report fresh poses again (in `pose`)."""
    newest_at: float | None = None
    """When the newest pose used at this step arrived (monotonic) [s], for bodies that report
    on clocks of their own (None: the world's own bodies, or no pose came)."""
    why: dict[int, str] = field(default_factory=dict)
    """Why each robot of `silent` counts as lost (its topic, or a foreign publisher)."""
    readings: tuple | None = None
    """The bodies' own obstacle readings (offset_robot [N,2], inside, sigma, valid [N]), or
    None: the world senses the scenario's obstacles at the poses."""
