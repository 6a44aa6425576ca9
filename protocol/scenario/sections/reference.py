"""The `reference` section: the leader's reference m(t), one of five kinds."""

from __future__ import annotations

from protocol.scenario.reader import MappingReader
from protocol.scenario.spec import (Circle, ConstantPoint, CosineLine, LineThenSinusoid,
                                    Quadrifolium, ReferenceSpec)

REFERENCE_KINDS = ("quadrifolium", "circle", "cosine_line", "line_sinusoid", "constant")


def parse_reference(root: MappingReader) -> ReferenceSpec:
    n = MappingReader(root.raw("reference"), "reference")
    kind = n.string("kind", choices=REFERENCE_KINDS)
    ref: ReferenceSpec
    if kind == "quadrifolium":
        ref = Quadrifolium(n.number("amplitude", positive=True), n.number("period", positive=True),
                           n.vec2("center", (0.0, 0.0)))
    elif kind == "circle":
        ref = Circle(n.number("radius", positive=True), n.number("period", positive=True),
                     n.vec2("center", (0.0, 0.0)), n.number("phase", 0.0))
    elif kind == "cosine_line":
        ref = CosineLine(n.vec2("start"), n.vec2("end"), n.number("period", positive=True))
    elif kind == "line_sinusoid":
        ref = LineThenSinusoid(n.vec2("start"), n.vec2("via"), n.vec2("end"),
                               n.number("line_duration", positive=True),
                               n.number("sine_duration", positive=True),
                               n.number("amplitude"))
    else:
        ref = ConstantPoint(n.vec2("point"))
    n.finish()
    return ref
