"""The compiled fleet step's arguments, packed in a few records instead of 52 positionals.

`engine.runner`'s kernels take these NamedTuples of arrays and scalars (numba
compiles attribute access on them to plain loads): what is fixed for a run (`Team`,
`Settings`, the obstacle field's arrays), what one step starts from (`StepInputs`), the earlier
steps faults may read (`History`) and what the step writes (`StepOutputs`). Field types must
stay the same from call to call, or numba compiles the kernels again for the new ones.

They cross from Python into the kernel as plain tuples (`tuple(record)`), and the kernel names
them again on entry (`Team(*fields)`): numba's dispatcher types a plain tuple of arrays in its
C fast path but a NamedTuple in Python, which cost about 10 us a step, half of a 4-robot step.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

VIEW, SENSE, SENSE_AND_MOVE, ROUND, MOVE = range(5)
"""The parts of a step that `engine.runner`'s `slice_step` runs for a slice of the robots
(`engine.threads`): `VIEW`, then `SENSE_AND_MOVE`; or with exchange rounds `SENSE`, each
`ROUND`, then `MOVE`."""


class Team(NamedTuple):
    """The fleet, fixed for a run (robots in the scenario's order)."""

    z: np.ndarray
    """[N,2] formation offsets"""
    nbr_index: np.ndarray
    nbr_weight: np.ndarray
    nbr_count: np.ndarray
    """`NeighbourTable`"""
    is_leader: np.ndarray
    """[N] bool"""


class Settings(NamedTuple):
    """The law's and the world's constants, fixed for a run."""

    gains: np.ndarray
    """gamma, lambda, k, d, ramp rate"""
    literal: bool
    release_paper: bool
    exact: bool
    exact_tolerance: float
    exact_max_rounds: int
    limits: np.ndarray
    """v_max, omega_max (inf: none)"""
    dt: float
    robot_sigma: float
    brute_force: bool
    faulty: bool
    """Network or process faults: neighbours' states and commands come from the held steps."""


class StepInputs(NamedTuple):
    """What step k starts from."""

    pose: np.ndarray
    """[N,3] true poses"""
    alpha_dot_prev: np.ndarray
    """[N,2] what each robot computed at step k-1 (the velocity its state carries)"""
    tau_prev: np.ndarray
    m: np.ndarray
    m_dot: np.ndarray
    use_sensed: bool
    """Take the sensing below instead of the world's ideal one (range finder, faults)"""
    sensed_offset: np.ndarray
    sensed_inside: np.ndarray
    sensed_sigma: np.ndarray
    sensed_valid: np.ndarray
    belief_pose: np.ndarray
    """[N,3] the pose each robot measures (the true one unless its sensing link holds an
    older one)"""
    live: np.ndarray
    """[N] bool: takes part in the step (`protocol.rules.membership`)"""
    hold_cmd: np.ndarray
    """[N,2] the loss policy's command for each lost body"""
    src_state: np.ndarray
    src_velocity: np.ndarray
    src_cmd: np.ndarray
    """Under faults, the held steps (`FaultSources.at`)"""


class History(NamedTuple):
    """Earlier steps, for the held messages under faults: what each robot published at step m
    (alpha_v), the velocity its state of step m carried, what it commanded."""

    alpha_v: np.ndarray
    velocity: np.ndarray
    cmd: np.ndarray


class StepOutputs(NamedTuple):
    """What step k writes (rows of the recording, and the next step's pose and phase)."""

    alpha: np.ndarray
    alpha_v: np.ndarray
    """the truth, from the world's control points"""
    alpha_dot: np.ndarray
    cmd: np.ndarray
    h: np.ndarray
    clearance: np.ndarray
    cmd_applied: np.ndarray
    """what the world integrated (delivered, loss policy, saturated)"""
    new_pose: np.ndarray
    new_tau: np.ndarray
    belief_alpha_v: np.ndarray
    """what each robot published (from the pose it measured)"""


class CalmInputs(NamedTuple):
    """The inputs of `StepInputs` that a step without faults or a range finder takes, the
    same at every step: everyone live, nothing held, no sensing of its own."""

    sensed_offset: np.ndarray
    sensed_inside: np.ndarray
    sensed_sigma: np.ndarray
    sensed_valid: np.ndarray
    live: np.ndarray
    hold_cmd: np.ndarray
    src_state: np.ndarray
    src_velocity: np.ndarray
    src_cmd: np.ndarray


class RunRows(NamedTuple):
    """The recording's row buffers (slot first) and the reference per step, for the kernel
    that runs many steps in one call."""

    pose: np.ndarray
    alpha: np.ndarray
    alpha_v: np.ndarray
    alpha_dot: np.ndarray
    cmd: np.ndarray
    cmd_applied: np.ndarray
    h: np.ndarray
    clearance: np.ndarray
    exact_rounds: np.ndarray
    published_alpha_v: np.ndarray
    """`History.alpha_v`"""
    velocity: np.ndarray
    """`History.velocity`"""
    reference: np.ndarray
    reference_dot: np.ndarray
    """[steps,2], by step (not slot)"""


class Carry(NamedTuple):
    """What one call of the many-steps kernel hands the next: pose, the velocity computed at
    the step before, phase (updated in place)."""

    pose: np.ndarray
    alpha_dot_prev: np.ndarray
    tau: np.ndarray


class Measured(NamedTuple):
    """Every robot's own view of step k: its control point, heading and reading (world frame)."""

    alpha: np.ndarray
    alpha_v: np.ndarray
    cos_t: np.ndarray
    sin_t: np.ndarray
    obstacle: np.ndarray
    inside: np.ndarray
    sigma: np.ndarray
    valid: np.ndarray


class SharedSteps(NamedTuple):
    """The working arrays of the many-steps kernel that several threads run at once
    (`engine.threads.SlicedStep.calm_steps`), each pair indexed by the step's parity: a step
    reads the one of its own and writes the other's, so that a thread already at the next step
    never overwrites what a slower one still reads of this one."""

    pose: np.ndarray
    """[2,N,3]"""
    tau: np.ndarray
    """[2,N]"""
    seen_alpha: np.ndarray
    """[2,N,2] `Measured.alpha`, and so on for its fields but alpha_v (the row of the step)"""
    seen_cos_t: np.ndarray
    seen_sin_t: np.ndarray
    seen_obstacle: np.ndarray
    seen_inside: np.ndarray
    seen_sigma: np.ndarray
    seen_valid: np.ndarray
    sensed: np.ndarray
    """[N,2]"""
    commands: np.ndarray
    """[N,2]"""
    meeting: np.ndarray
    """`model.compiled.meeting_state`"""

    @classmethod
    def empty(cls, robots: int, meeting: np.ndarray) -> "SharedSteps":
        pair = (2, robots)
        return cls(np.empty((*pair, 3)), np.empty(pair), np.empty((*pair, 2)), np.empty(pair),
                   np.empty(pair), np.empty((*pair, 2)), np.empty(pair, dtype=np.bool_),
                   np.empty(pair), np.empty(pair, dtype=np.bool_), np.empty((robots, 2)),
                   np.empty((robots, 2)), meeting)
