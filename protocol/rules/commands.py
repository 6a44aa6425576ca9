"""Which command the world applies to a live robot under network faults: the newest one its
link has delivered (latest value wins), held until a newer one arrives; none yet: zero.

Written with plain indexing, so that numba compiles it for the in-process engine's step and the
world process runs it as it is."""


def delivered(held: int, commands, i: int) -> tuple[float, float]:
    """Robot i's command from `commands` [T,N,2] of step `held`, the newest its link has
    delivered (-1: none yet, so (0, 0))."""
    if held < 0:
        return 0.0, 0.0
    return commands[held][i][0], commands[held][i][1]
