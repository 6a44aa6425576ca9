"""Eq. (2): the control point, the point d ahead of the wheel axis.

The robot computes its own from the pose it measures, the world from the true pose (that is
where it senses from), the scenario checks from the start poses and the figures from a recorded
trajectory. The scalar form is plain `math`, so the processes run it as Python and the kernels
compile the very same operations with numba.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


def control_point(x: float, y: float, theta: float, d: float
                  ) -> tuple[float, float, float, float]:
    """(alpha_x, alpha_y, cos(theta), sin(theta)) from the wheel-axis pose (x, y [m], theta
    [rad]); the heading's cosine and sine come along because the law rotates with them."""
    c = math.cos(theta)
    s = math.sin(theta)
    return x + d * c, y + d * s, c, s


def control_points(pose: np.ndarray, d: float) -> np.ndarray:
    """`control_point` over poses [..., 3] -> [..., 2], for drawing and analysis: numpy's cos
    and sin may differ from `math`'s in the last bit, so no engine steps with this one."""
    import numpy as np      # here: a robot process imports this module and never loads numpy
    return pose[..., :2] + d * np.stack([np.cos(pose[..., 2]), np.sin(pose[..., 2])], -1)
