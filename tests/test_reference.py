"""Reference trajectories: exact derivatives and the paper's end points."""

from __future__ import annotations

import math

import pytest

from model.reference import evaluate
from protocol.scenario.spec import Circle, ConstantPoint, CosineLine, LineThenSinusoid, Quadrifolium

REFS = [Quadrifolium(4.0, 200.0), Circle(5.0, 180.0, (1.0, -1.0), 0.3),
        CosineLine((-0.7, -2.0), (1.1, 2.0), 30.0),
        LineThenSinusoid((4, 7), (11, -2), (15, -2), 7.0, 4.0, 1.0), ConstantPoint((2.0, 3.0))]


@pytest.mark.parametrize("ref", REFS, ids=lambda r: r.kind)
def test_derivative_matches_central_difference(ref) -> None:
    h = 1e-6
    for t in [0.37 * i for i in range(1, 60)]:
        (xp, yp), _ = evaluate(ref, t + h)
        (xm, ym), _ = evaluate(ref, t - h)
        _, (dx, dy) = evaluate(ref, t)
        assert dx == pytest.approx((xp - xm) / (2 * h), abs=1e-6)
        assert dy == pytest.approx((yp - ym) / (2 * h), abs=1e-6)


def test_paper_end_points() -> None:
    assert evaluate(Quadrifolium(4.0, 200.0), 200.0)[0] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert evaluate(Circle(5.0, 180.0), 180.0)[0] == pytest.approx((5.0, 0.0), abs=1e-12)
    line = CosineLine((-0.7, -2.0), (1.1, 2.0), 30.0)
    assert evaluate(line, 0.0) == ((-0.7, -2.0), (0.0, 0.0))
    assert evaluate(line, 45.0) == ((1.1, 2.0), (0.0, 0.0))
    two_part = LineThenSinusoid((4, 7), (11, -2), (15, -2), 7.0, 4.0, 1.0)
    assert evaluate(two_part, 7.0)[0] == pytest.approx((11.0, -2.0))
    assert evaluate(two_part, 7.0)[1] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert evaluate(two_part, 11.0)[0] == pytest.approx((15.0, -2.0), abs=1e-12)
    (_, y_peak), _ = evaluate(two_part, 7.0 + 4.0 * math.acos(0.5) / math.pi)   # s = 1/4
    assert y_peak == pytest.approx(-1.0)
