"""Hard limits on a scenario's sizes, checked before anything of that size is built.

Far above any real run, they turn a typo (an extra zero or six) into an error instead of a run
that eats the machine."""

from __future__ import annotations

MAX_ROBOTS = 100_000
MAX_EDGES = 1_000_000
MAX_STEPS = 10_000_000
"""duration / dt"""
MAX_OBSTACLES = 1_000
MAX_POLYGON_VERTICES = 1_000
MAX_BEAMS = 10_000
MAX_EXACT_ROUNDS = 10_000
MAX_FAULTS = 1_000
MAX_PROCESS_EVENTS = 10_000
