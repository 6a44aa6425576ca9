"""Exact neighbour velocities: the exchange rounds of a step and when they end.

With `controller.neighbour_velocity: exact` the robots exchange their velocities again and
compute again, round after round, until no follower's velocity changed by more than the
tolerance from one round to the next (or the round limit). The world process (which asks for
each round) and the in-process engine (whose compiled step runs them) end on the same round
because both ask `settled`. Written with plain indexing, so that numba compiles it for the
engine and the world runs it as it is."""


def settled(new, old, is_leader, tolerance: float) -> bool:
    """Whether a round changed no follower's velocity ([N,2] `new` against `old`) by more than
    `tolerance` in either component."""
    change = 0.0
    for i in range(len(is_leader)):
        if not is_leader[i]:
            change = max(change, abs(new[i][0] - old[i][0]), abs(new[i][1] - old[i][1]))
    return change <= tolerance
