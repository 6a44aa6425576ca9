"""A fleet's step on several threads, each over its own contiguous slice of the robots.

Within a step every robot's sensing, law and motion read only what the step starts from and
what the step's earlier parts wrote for every robot, and each robot's rows are written by the
slice that holds it: so the step's parts (`engine.runner.SliceKernels`, compiled kernels that
release the GIL) run over slices of the robots on several threads, which meet between parts,
and the results are the one-thread step's bit for bit, however the robots are sliced. The
calling thread and a pool of the others take the slices in turn.

A run that needs no Python between its steps (no faults, no range finder, no exchange rounds)
goes further (`SlicedStep.calm_steps`): every thread runs the many-steps kernel itself
(`engine.runner`'s `shared_steps`), takes slices from a counter and meets the others once a step
inside the compiled call (`model.compiled.meet`): a step then costs no Python, no hand-off to
the pool and one meeting instead of two.

numba's `parallel=True` (`prange`) is not used: its cached kernels crashed a process that loaded
them after two processes had compiled them at once (numba issue #4807), and a parallel step
kernel, its loops fused, ran 50 times slower (docs/results.md).
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from engine.kernel_records import (MOVE, ROUND, SENSE, SENSE_AND_MOVE, VIEW, Carry, RunRows,
                                   Settings, SharedSteps, StepOutputs, Team)
from model import compiled
from protocol.shell import usable_cores

ROBOTS_PER_THREAD = 1000
"""The fewest robots a thread of `fleet sim` is given when the number of threads is automatic
(`threads_for`): 2 threads from 2000 robots. Measured with `bench/scale.py --threads 1 2
--rounds 3` (grid formations, 10 s) on this 2-core VM, shared with other work: the stepping of
1000 and 1500 robots took as long on 2 threads as on 1 (0.85-1.13x, the parts of a step meet
twice a step and the threads' calls cost against a step of about 1 ms), 2000 robots 1.1-1.3x
less, 3000 robots 1.3-1.5x less and 10,000 1.3-1.6x (docs/results.md)."""


def threads_for(robots: int, cores: int | None = None,
                robots_per_thread: int = ROBOTS_PER_THREAD) -> int:
    """The threads `fleet sim` steps `robots` on by default: as many as the cores it may use
    (`usable_cores`), but no fewer than `robots_per_thread` robots each (at least 1)."""
    cores = usable_cores() if cores is None else cores
    return max(1, min(cores, robots // robots_per_thread))


ROBOTS_PER_SLICE = 500
"""The fewest robots in a slice. A step's part is cut into several slices per thread (at most
`SLICES_PER_THREAD`), which the threads take in turn as each finishes one: a thread the machine
has paused (another process wanted the core) then holds up the step by one slice at most, not by
its whole share. Each slice costs a call from Python (about 10 us)."""
SLICES_PER_THREAD = 8

SHARED_SLICE_ROBOTS = 128
"""Robots a slice of the many-steps kernel that the threads run together (`calm_steps`): a
slice costs an atomic add there, not a call from Python."""


class SlicedStep:
    """`Kernels.fleet_step` on `threads` threads (a callable with its arguments). Close it
    (`with`) to end the pool's threads."""

    def __init__(self, slices: Any, robots: int, threads: int) -> None:
        self.kernels = slices
        self.threads = threads
        count = min(max(robots // ROBOTS_PER_SLICE, threads), threads * SLICES_PER_THREAD,
                    robots)
        self.ranges = _slices(robots, count)
        # VIEW is little work a robot: a slice a thread, or the calls would cost as much
        self.view_ranges = _slices(robots, min(threads, robots))
        self.pool = ThreadPoolExecutor(threads - 1, thread_name_prefix="fleet-step")
        self.compiled = False
        # the step's working arrays, every element written each step before it is read
        self.seen = (np.empty((robots, 2)), np.empty(robots), np.empty(robots),
                     np.empty((robots, 2)), np.empty(robots, dtype=np.bool_),
                     np.empty(robots), np.empty(robots, dtype=np.bool_))
        self.sensed = np.empty((robots, 2))
        self.commands = np.empty((robots, 2))
        self.previous = np.empty((robots, 2))
        self.grid = slices.grid(np.zeros((1, 2)), 1.0)    # a stand-in until VIEW is done
        # the many-steps kernel's: slices handed out inside the compiled call cost no call
        # from Python each, so they are smaller (a thread the machine pauses holds the
        # others up by less)
        self.slice_robots = max(1, min(SHARED_SLICE_ROBOTS, -(-robots // threads)))
        self.shared = SharedSteps.empty(robots, compiled.meeting_state(threads,
                                                                       self.slice_robots))
        self.compiled_calm = False

    def __call__(self, team: tuple, field: tuple, settings: tuple, step: tuple,
                 history: tuple, out: tuple) -> int:
        """One step, as `fleet_step` takes it; returns the exchange rounds used."""
        constants, outputs = Settings(*settings), StepOutputs(*out)
        alpha, *others = self.seen
        seen = (alpha, outputs.belief_alpha_v, *others)   # `Measured`'s fields
        records = (team, field, settings, step, history, out, seen, self.sensed, self.commands)
        self._each(VIEW, records)
        self.grid = self.kernels.grid(outputs.alpha, constants.robot_sigma)
        if not constants.exact:
            self._each(SENSE_AND_MOVE, records)
            self.compiled = True
            return 1
        self._each(SENSE, records)
        rounds = 1
        while rounds < constants.exact_max_rounds:
            self.previous[:, :] = outputs.alpha_dot
            self._each(ROUND, records)
            rounds += 1
            if self.kernels.settled(outputs.alpha_dot, self.previous, Team(*team).is_leader,
                                    constants.exact_tolerance):
                break
        self._each(MOVE, records)
        self.compiled = True
        return rounds

    def _each(self, part: int, records: tuple) -> None:
        """The step's `part` for every slice, the threads (this one and the pool's) each
        taking the next slice left until none is; returns when all are done. Until a whole
        step has run, the slices run here one after the other, so that the kernel is compiled
        (or loaded) once, not by two threads at the same time."""
        kernel, grid, previous = self.kernels.step, self.grid, self.previous
        # shared: next() on it is atomic under the GIL
        left = iter(self.view_ranges if part == VIEW else self.ranges)

        def take_slices() -> None:
            for first, end in left:
                kernel(part, *records, grid, previous, first, end)

        if not self.compiled:
            take_slices()
            return
        helpers: list[Future[None]] = [self.pool.submit(take_slices)
                                       for _ in range(self.threads - 1)]
        try:
            take_slices()
        finally:
            for helper in helpers:      # even after an error: no thread still writes rows
                helper.result()

    def calm_steps(self, kernel: Any, records: tuple, carry: Carry, first: int, end: int,
                   first_slot: int) -> None:
        """Steps first..end-1 of a run that needs no Python between steps (the many-steps
        kernel, `shared_steps`, without exchange rounds), run by every thread at once: `records`
        are its team, field, settings, calm inputs and rows; `carry` what step `first` starts
        from, updated to what step `end` starts from. A thread that fails aborts the others'
        meeting, and its error is raised here once all have returned."""
        shared = self.shared
        shared.pose[0] = carry.pose
        shared.tau[0] = carry.tau
        if end <= first or not self.compiled_calm:
            # compiled (or loaded) by one thread: a call of no steps never meets
            kernel(*records, tuple(carry), tuple(shared), first, first, first_slot, 0)
            self.compiled_calm = True
            if end <= first:
                return
        shared.meeting[:] = compiled.meeting_state(self.threads, self.slice_robots)

        def run(thread: int) -> bool:
            try:
                return bool(kernel(*records, tuple(carry), tuple(shared), first, end,
                                   first_slot, thread))
            except BaseException:
                shared.meeting[compiled.MEET_ABORT] = 1      # the others stop waiting
                raise

        helpers = [self.pool.submit(run, thread) for thread in range(1, self.threads)]
        try:
            met = run(0)
        finally:        # even after an error: no thread still writes rows
            helped = [helper.result() for helper in helpers]
        if not (met and all(helped)):
            raise RuntimeError("the stepping threads' meeting was aborted")
        last = (end - first) % 2
        carry.pose[:, :] = shared.pose[last]
        carry.tau[:] = shared.tau[last]
        carry.alpha_dot_prev[:, :] = RunRows(*records[4]).alpha_dot[first_slot + end - first - 1]

    def close(self) -> None:
        self.pool.shutdown(wait=True)

    def __enter__(self) -> "SlicedStep":
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def _slices(robots: int, count: int) -> list[tuple[int, int]]:
    """`count` contiguous (first, end) ranges of about equal size covering 0..robots-1."""
    bounds = np.linspace(0, robots, count + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
