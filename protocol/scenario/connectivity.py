"""Connected components of the communication graph (a fleet must be one component to agree,
and the world checks which robots are still reachable after losses)."""

from __future__ import annotations

from protocol.scenario.spec import Edge


def graph_components(ids: list[str], edges: tuple[Edge, ...]) -> list[list[str]]:
    """Connected components of the graph on `ids` (edges to other ids are ignored), each in
    the order of `ids`."""
    adjacency: dict[str, set[str]] = {i: set() for i in ids}
    for e in edges:
        if e.a in adjacency and e.b in adjacency:
            adjacency[e.a].add(e.b)
            adjacency[e.b].add(e.a)
    position = {rid: i for i, rid in reversed(list(enumerate(ids)))}
    seen: set[str] = set()
    components = []
    for start in ids:
        if start in seen:
            continue
        stack, comp = [start], []
        seen.add(start)
        while stack:
            node = stack.pop()
            comp.append(node)
            for nxt in adjacency[node]:
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append(nxt)
        components.append(sorted(comp, key=position.__getitem__))
    return components
