"""The schema of `trajectory.npz`: the arrays every engine records, in one order.

Every engine records into one `model.trajectory.Trajectory` (the world process row by row,
`fleet sim`'s engine whole) and writes it through `trajectory_arrays`, so the files they
produce have the same keys and the checks that compare them compare everything."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

ROW_KEYS = ("pose", "alpha", "alpha_v", "alpha_dot", "cmd", "cmd_applied", "h", "clearance",
            "reference", "exact_rounds", "live")
"""The arrays with one row per recorded step, after `t` and `robots`."""

TRAJECTORY_KEYS = ("t", "robots", *ROW_KEYS)


def trajectory_arrays(t: np.ndarray, robots: Sequence[str], rows: dict[str, np.ndarray]
                      ) -> dict[str, np.ndarray]:
    """The arrays of `trajectory.npz` from the times, the robot ids and every `ROW_KEYS` array
    (a missing or extra one is an error: the schema is the same in every engine)."""
    if set(rows) != set(ROW_KEYS):
        missing, extra = sorted(set(ROW_KEYS) - set(rows)), sorted(set(rows) - set(ROW_KEYS))
        raise ValueError(f"trajectory rows: missing {missing}, unexpected {extra}")
    return {"t": t, "robots": np.array(robots), **{key: rows[key] for key in ROW_KEYS}}
