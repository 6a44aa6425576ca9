"""Leader reference trajectories m(t) with their exact derivatives.

Plain-float functions (math, not numpy) so the leader process and the in-process reference run
evaluate exactly the same operations for a given time t [s].
"""

from __future__ import annotations

import math

from protocol.scenario.spec import (Circle, ConstantPoint, CosineLine, LineThenSinusoid,
                                    Quadrifolium, ReferenceSpec)

Point = tuple[float, float]


def _cosine_progress(t: float, duration: float) -> tuple[float, float]:
    """s(t) = (1 - cos(pi t/T))/2 on [0, T], clamped outside; returns (s, ds/dt)."""
    if t <= 0.0:
        return 0.0, 0.0
    if t >= duration:
        return 1.0, 0.0
    w = math.pi / duration
    return 0.5 * (1.0 - math.cos(w * t)), 0.5 * w * math.sin(w * t)


def evaluate(ref: ReferenceSpec, t: float) -> tuple[Point, Point]:
    """Return (m(t), dm/dt(t)) in the world frame [m], [m/s]."""
    if isinstance(ref, Quadrifolium):
        w1, w2 = 4.0 * math.pi / ref.period, 2.0 * math.pi / ref.period
        s1, c1 = math.sin(w1 * t), math.cos(w1 * t)
        s2, c2 = math.sin(w2 * t), math.cos(w2 * t)
        a = ref.amplitude
        m = (ref.center[0] + a * s1 * c2, ref.center[1] + a * s1 * s2)
        dm = (a * (w1 * c1 * c2 - w2 * s1 * s2), a * (w1 * c1 * s2 + w2 * s1 * c2))
        return m, dm
    if isinstance(ref, Circle):
        w = 2.0 * math.pi / ref.period
        phi = w * t + ref.phase
        s, c = math.sin(phi), math.cos(phi)
        return ((ref.center[0] + ref.radius * c, ref.center[1] + ref.radius * s),
                (-ref.radius * w * s, ref.radius * w * c))
    if isinstance(ref, CosineLine):
        return _segment(ref.start, ref.end, *_cosine_progress(t, ref.period))
    if isinstance(ref, LineThenSinusoid):
        if t <= ref.line_duration:
            return _segment(ref.start, ref.via, *_cosine_progress(t, ref.line_duration))
        s, ds = _cosine_progress(t - ref.line_duration, ref.sine_duration)
        (bx, by), (dbx, dby) = _segment(ref.via, ref.end, s, ds)
        ex, ey = ref.end[0] - ref.via[0], ref.end[1] - ref.via[1]
        length = math.hypot(ex, ey)
        px, py = -ey / length, ex / length
        wave = ref.amplitude * math.sin(2.0 * math.pi * s)
        dwave = ref.amplitude * 2.0 * math.pi * math.cos(2.0 * math.pi * s) * ds
        return (bx + wave * px, by + wave * py), (dbx + dwave * px, dby + dwave * py)
    if isinstance(ref, ConstantPoint):
        return (ref.point[0], ref.point[1]), (0.0, 0.0)
    raise TypeError(f"unknown reference {ref!r}")


def _segment(a: Point, b: Point, s: float, ds: float) -> tuple[Point, Point]:
    ex, ey = b[0] - a[0], b[1] - a[1]
    return (a[0] + s * ex, a[1] + s * ey), (ds * ex, ds * ey)
