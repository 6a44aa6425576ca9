"""The `graph` section: the communication graph's weighted, undirected edges."""

from __future__ import annotations

from typing import Any, Mapping

from protocol.scenario.connectivity import graph_components
from protocol.scenario.errors import ScenarioError, shown
from protocol.scenario.limits import MAX_EDGES
from protocol.scenario.reader import MappingReader, check_count, read_number, some
from protocol.scenario.spec import Edge


def parse_graph(root: MappingReader, positions: dict[str, int]) -> tuple[Edge, ...]:
    """Edges between known robots, no self-loops or duplicates, and one connected component
    (a fleet split in two cannot agree on one formation)."""
    graph = root.node("graph", default_empty=False)
    edges_raw = graph.sequence("edges", [])
    graph.finish()
    check_count(len(edges_raw), MAX_EDGES, "graph.edges", "edges")
    edges = tuple(_parse_edge(e, f"graph.edges[{i}]") for i, e in enumerate(edges_raw))
    pairs: dict[frozenset[str], int] = {}
    for i, e in enumerate(edges):
        for end in (e.a, e.b):
            if end not in positions:
                raise ScenarioError(f"graph.edges[{i}]", f"edge to unknown robot {shown(end)}")
        if e.a == e.b:
            raise ScenarioError(f"graph.edges[{i}]", f"self-loop on {shown(e.a)}")
        pair = frozenset((e.a, e.b))
        if pair in pairs:
            raise ScenarioError(f"graph.edges[{i}]", f"duplicate edge {e.a}-{e.b} "
                                f"(also graph.edges[{pairs[pair]}])")
        pairs[pair] = i
    components = graph_components(list(positions), edges)
    if len(components) > 1:
        listed = some(["{" + some(c) + "}" for c in components], sep="; ")
        raise ScenarioError("graph.edges", f"the communication graph is disconnected; "
                            f"{len(components)} components: {listed}")
    return edges


def _parse_edge(value: Any, path: str) -> Edge:
    if isinstance(value, Mapping):
        n = MappingReader(value, path)
        a, b = n.raw("a"), n.raw("b")
        weight = n.number("weight", 1.0)
        n.finish()
    elif isinstance(value, (list, tuple)) and len(value) in (2, 3):
        a, b = value[0], value[1]
        weight = read_number(value[2], f"{path}[2]") if len(value) == 3 else 1.0
    else:
        raise ScenarioError(path, f"expected [a, b] or [a, b, weight] or {{a, b, weight}}, "
                            f"got {shown(value)}")
    for key, end in (("a", a), ("b", b)):
        if not isinstance(end, str):
            raise ScenarioError(f"{path}.{key}", f"expected a robot id, got {shown(end)}")
    if weight <= 0:
        raise ScenarioError(f"{path}.weight", f"edge weight must be > 0, got {weight:g}")
    return Edge(a, b, weight)
