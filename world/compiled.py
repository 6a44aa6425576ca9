"""numba-compiled versions of the world's scalar functions, for the world process and the
reference run. They are compiled from the same source the tests check in plain Python.

This is the one module that imports numba (the reference run takes `jit` from here), so it is
where numba's on-disk cache is placed: `NUMBA_CACHE_DIR` if the user set it, else
`$XDG_CACHE_HOME/formation-lab` (default `~/.cache/formation-lab`), which is writable also when
the package sits in a read-only site-packages. `compiling_notice` tells the user when the
kernels are not cached yet: compiling them takes about half a minute, once.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar


def cache_dir() -> Path:
    """Where numba caches the compiled kernels."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "formation-lab"


if not os.environ.get("NUMBA_CACHE_DIR"):
    os.environ["NUMBA_CACHE_DIR"] = str(cache_dir())    # read by numba when it is imported

import numba  # noqa: E402

if not numba.config.CACHE_DIR:       # numba was imported before this module
    numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]

from world import kinematics, sensing  # noqa: E402

F = TypeVar("F", bound=Callable[..., Any])


def jit(function: F) -> F:
    """numba.njit(cache=True): compiled on first call, then loaded from `cache_dir()`."""
    return numba.njit(cache=True)(function)  # type: ignore[no-any-return]


control_point = jit(kinematics.control_point)
saturate = jit(kinematics.saturate)
integrate = jit(kinematics.integrate)
nearest_obstacle = jit(sensing.nearest_obstacle)
to_robot_frame = jit(sensing.to_robot_frame)

COMPILING_MESSAGE = "compiling the simulation kernels (first run only, ~30 s)..."


class compiling_notice:
    """A context around the first call of a set of kernels: if they are not in the cache yet
    (no mark for this version of their sources), it prints `COMPILING_MESSAGE` to stderr,
    and marks them cached once the block has run.

        with compiling_notice(sources):
            kernel(...)
    """

    def __init__(self, sources: Iterable[str | Path]) -> None:
        digest = hashlib.sha256(f"{numba.__version__} {sys.version}".encode())
        for source in sources:       # where they are, too: numba caches per source path
            digest.update(str(Path(source).resolve()).encode())
            digest.update(Path(source).read_bytes())
        self.mark = cache_dir() / f"kernels-{digest.hexdigest()[:16]}.cached"
        self.compiling = False

    def __enter__(self) -> "compiling_notice":
        self.compiling = not self.mark.exists()
        if self.compiling:
            print(COMPILING_MESSAGE, file=sys.stderr, flush=True)
        return self

    def __exit__(self, kind: object, error: object, trace: object) -> None:
        if self.compiling and kind is None:
            try:
                self.mark.parent.mkdir(parents=True, exist_ok=True)
                self.mark.touch()
            except OSError:          # a read-only cache: numba cannot keep the kernels either
                pass


@jit
def sense_all(pose, d, robot_sigma, cx, cy, cr, cs, vx, vy, ps, pc, psig, alpha, offset_robot,
              inside, sigma, valid, clearance):
    """Control points and ideal sensing (robot frame) of every robot, into the given arrays."""
    n = pose.shape[0]
    for i in range(n):
        ax, ay = control_point(pose[i, 0], pose[i, 1], pose[i, 2], d)
        alpha[i, 0] = ax
        alpha[i, 1] = ay
    for i in range(n):
        ox, oy, ins, sig, ok, clear = nearest_obstacle(i, alpha[:, 0], alpha[:, 1], n,
                                                       robot_sigma, cx, cy, cr, cs, vx, vy, ps,
                                                       pc, psig)
        rx, ry = to_robot_frame(ox, oy, math.cos(pose[i, 2]), math.sin(pose[i, 2]))
        offset_robot[i, 0] = rx
        offset_robot[i, 1] = ry
        inside[i] = ins
        sigma[i] = sig
        valid[i] = ok
        clearance[i] = clear
