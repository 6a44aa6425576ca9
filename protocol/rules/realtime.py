"""The realtime clock's fractions of a period, which the robots and the world must agree on."""

ANSWER_FRACTION = 0.75
"""The part of a period a robot has, after its sensing went out, to answer: a robot computes
with the latest neighbour states it has at this point (its fallback), and the world takes the
commands that came by then."""

LATE_FRACTION = 0.25
"""A loop (a robot's or the world's) waking this part of a period past its deadline counts a
late tick."""
