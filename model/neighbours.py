"""A uniform grid (cell list, spatially hashed) over points, to find each robot's nearest other
robot and the pairs of touching bodies in O(N) per step instead of looking at every pair.

Plain scalar code on numpy arrays, compiled with numba in `model.compiled` (the tests also run
it as Python). The grid is rebuilt every step: each point's cell (cx, cy), then a counting sort
of the points by the hash of their cell into about 2 N buckets, so memory stays O(N) however
spread out the fleet is (a ring formation leaves most cells of its bounding box empty).

`nearest_robot` is exact: it visits only cells that can hold a robot whose clearance is no more
than the best found so far or than `bound` (the best clearance among the static obstacles,
which a robot has to beat), and looks at every robot when that would be more cells than about
four per robot. Either way it returns what the brute-force loop over every other robot would
return, ties included (the lowest index wins).
"""

from __future__ import annotations

import math

import numpy as np

RING_SLACK = 1e-6
"""Fraction of a cell added to the reach of a search, so that rounding (in a clearance, or in
the cell of a point on a cell's edge) can never hide a robot within the reach."""

MAX_CELLS_PER_SIDE = 1 << 20
"""Cells along the larger side of the fleet's bounding box, at most (keeps cell indices and
hashes in range for any spread)."""


def grid_shape(x: np.ndarray, y: np.ndarray, n: int, reach: float
               ) -> tuple[float, float, float, int, int]:
    """(x0, y0 [m], cell [m], nx, ny) for the finite points among the first n: cells at least
    `reach` wide and about half the mean spacing of points spread evenly over their
    bounding box (small enough for points along an outline, which are denser than that)."""
    x0 = math.inf
    y0 = math.inf
    x1 = -math.inf
    y1 = -math.inf
    for i in range(n):
        if math.isfinite(x[i]) and math.isfinite(y[i]):
            x0 = min(x0, x[i])
            y0 = min(y0, y[i])
            x1 = max(x1, x[i])
            y1 = max(y1, y[i])
    if x0 > x1:                        # no finite point
        return 0.0, 0.0, 1.0, 1, 1
    width = x1 - x0
    height = y1 - y0
    cell = max(reach, 1.0 * math.sqrt(width * height / max(n, 1)),
               max(width, height) / MAX_CELLS_PER_SIDE, 1e-9)
    return x0, y0, cell, int(width / cell) + 1, int(height / cell) + 1


def contact_grid_shape(x: np.ndarray, y: np.ndarray, n: int, reach: float
                       ) -> tuple[float, float, float, int, int]:
    """(x0, y0 [m], cell [m], nx, ny) for `touching_pairs`: cells as small as `reach` allows
    (only the 3 x 3 cells around a point are looked at, so a smaller cell means fewer points
    in them; `grid_shape`'s cells, sized for the nearest-robot search over points spread
    evenly, hold dozens of points each along a ring's outline)."""
    x0 = math.inf
    y0 = math.inf
    x1 = -math.inf
    y1 = -math.inf
    for i in range(n):
        if math.isfinite(x[i]) and math.isfinite(y[i]):
            x0 = min(x0, x[i])
            y0 = min(y0, y[i])
            x1 = max(x1, x[i])
            y1 = max(y1, y[i])
    if x0 > x1:                        # no finite point
        return 0.0, 0.0, 1.0, 1, 1
    width = x1 - x0
    height = y1 - y0
    cell = max(reach, max(width, height) / MAX_CELLS_PER_SIDE, 1e-9)
    return x0, y0, cell, int(width / cell) + 1, int(height / cell) + 1


def build_grid(x: np.ndarray, y: np.ndarray, n: int, x0: float, y0: float, cell: float,
               nx: int, ny: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(start [B+1], order [M], cell_x [n], cell_y [n]): each point's cell (-1 for a point
    with a non-finite coordinate, which is left out), and the points of bucket b as
    order[start[b]:start[b+1]], in increasing index. A bucket is a cell (b = cy * nx + cx)
    when there are at most 4 n cells, else the cells hashed to b among about 2 n buckets."""
    dense = nx * ny <= 4 * n
    buckets = nx * ny
    if not dense:
        buckets = 1
        while buckets < 2 * n:
            buckets *= 2
    start = np.zeros(buckets + 1, dtype=np.int64)
    cell_x = np.full(n, -1, dtype=np.int64)
    cell_y = np.full(n, -1, dtype=np.int64)
    home = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        if math.isfinite(x[i]) and math.isfinite(y[i]):
            cell_x[i] = min(max(int((x[i] - x0) / cell), 0), nx - 1)
            cell_y[i] = min(max(int((y[i] - y0) / cell), 0), ny - 1)
            home[i] = (cell_y[i] * nx + cell_x[i] if dense else
                       ((cell_x[i] * 73856093) ^ (cell_y[i] * 19349663)) & (buckets - 1))
            start[home[i] + 1] += 1
    for b in range(buckets):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    order = np.empty(start[buckets], dtype=np.int64)
    for i in range(n):
        if home[i] >= 0:
            order[fill[home[i]]] = i
            fill[home[i]] += 1
    return start, order, cell_x, cell_y


def nearest_robot(i: int, x: np.ndarray, y: np.ndarray, n: int, robot_sigma: float,
                  bound: float, x0: float, y0: float, cell: float, nx: int, ny: int,
                  start: np.ndarray, order: np.ndarray, cell_x: np.ndarray, cell_y: np.ndarray
                  ) -> tuple[int, float]:
    """(j, clearance [m]) of the other robot with the smallest clearance
    sqrt(dx^2 + dy^2) - robot_sigma from point i (the lowest j among equals), if that clearance
    is <= `bound`; else (-1, inf). Robots that cannot come below `bound` are never visited.
    Rings of cells around i's cell until one robot is found (or none can beat `bound`), then the
    cells of the square that holds every robot whose clearance could be that small; every
    robot instead when that area has more cells than about four per robot."""
    px, py = x[i], y[i]
    best, best_j = math.inf, -1
    ci, cj = cell_x[i], cell_y[i]
    buckets = start.shape[0] - 1
    dense = nx * ny <= 4 * n
    visited = -1                                   # rings 0..visited are done
    everyone = False
    while visited < max(nx, ny) and best == math.inf:
        r = visited + 1
        if r > 0 and (r - 1 - RING_SLACK) * cell - robot_sigma > bound:
            break                                  # ring r and beyond are all worse
        if (2 * r + 1) * (2 * r + 1) > 4 * n:
            everyone = True
            break
        for gy in range(max(cj - r, 0), min(cj + r, ny - 1) + 1):
            step = 1 if (gy == cj - r or gy == cj + r) else 2 * r
            for gx in range(ci - r, ci + r + 1, step):
                if gx < 0 or gx >= nx:
                    continue
                b = (gy * nx + gx if dense
                         else ((gx * 73856093) ^ (gy * 19349663)) & (buckets - 1))
                for slot in range(start[b], start[b + 1]):
                    j = order[slot]
                    if j == i or cell_x[j] != gx or cell_y[j] != gy:
                        continue
                    vx = px - x[j]
                    vy = py - y[j]
                    clearance = math.sqrt(vx * vx + vy * vy) - robot_sigma
                    if clearance < best or (clearance == best and j < best_j):
                        best = clearance
                        best_j = j
        visited = r
    reach = min(best, bound) + robot_sigma + RING_SLACK * cell
    if not everyone and reach < math.inf:
        lo_x = min(max(int((px - reach - x0) / cell), 0), nx - 1)
        hi_x = min(max(int((px + reach - x0) / cell), 0), nx - 1)
        lo_y = min(max(int((py - reach - y0) / cell), 0), ny - 1)
        hi_y = min(max(int((py + reach - y0) / cell), 0), ny - 1)
        everyone = (hi_x - lo_x + 1) * (hi_y - lo_y + 1) > 4 * n
        if not everyone:
            for gy in range(lo_y, hi_y + 1):
                for gx in range(lo_x, hi_x + 1):
                    if max(abs(gx - ci), abs(gy - cj)) <= visited:
                        continue
                    b = (gy * nx + gx if dense
                         else ((gx * 73856093) ^ (gy * 19349663)) & (buckets - 1))
                    for slot in range(start[b], start[b + 1]):
                        j = order[slot]
                        if j == i or cell_x[j] != gx or cell_y[j] != gy:
                            continue
                        vx, vy = px - x[j], py - y[j]
                        clearance = math.sqrt(vx * vx + vy * vy) - robot_sigma
                        if clearance < best or (clearance == best and j < best_j):
                            best, best_j = clearance, j
    if everyone:                                   # far out: every robot is cheaper
        best, best_j = math.inf, -1
        for j in range(n):
            if j == i:
                continue
            vx = px - x[j]
            vy = py - y[j]
            clearance = math.sqrt(vx * vx + vy * vy) - robot_sigma
            if clearance < best:
                best = clearance
                best_j = j
    if best > bound:
        return -1, math.inf
    return best_j, best


def touching_pairs(x: np.ndarray, y: np.ndarray, n: int, reach: float, nx: int, ny: int,
                   start: np.ndarray, order: np.ndarray, cell_x: np.ndarray,
                   cell_y: np.ndarray) -> np.ndarray:
    """[M] codes i * n + j (i < j, increasing) of the pairs with sqrt(dx^2 + dy^2) < reach,
    on a grid of cells wider than reach (`contact_grid_shape(x, y, n, reach * (1 +
    RING_SLACK))`, or any wider: a
    point rounded into the next cell stays within one ring). Points with a non-finite
    coordinate touch nothing (as in that comparison)."""
    found = np.empty(16, dtype=np.int64)
    count = 0
    buckets = start.shape[0] - 1
    dense = nx * ny <= 4 * n
    for i in range(n):
        ci = cell_x[i]
        cj = cell_y[i]
        if ci < 0:
            continue
        for gy in range(max(cj - 1, 0), min(cj + 1, ny - 1) + 1):
            for gx in range(max(ci - 1, 0), min(ci + 1, nx - 1) + 1):
                b = (gy * nx + gx if dense
                         else ((gx * 73856093) ^ (gy * 19349663)) & (buckets - 1))
                for slot in range(start[b], start[b + 1]):
                    j = order[slot]
                    if j <= i or cell_x[j] != gx or cell_y[j] != gy:
                        continue
                    vx = x[i] - x[j]
                    vy = y[i] - y[j]
                    if math.sqrt(vx * vx + vy * vy) < reach:
                        if count == found.shape[0]:
                            grown = np.empty(2 * count, dtype=np.int64)
                            grown[:count] = found
                            found = grown
                        found[count] = i * n + j
                        count += 1
    return np.sort(found[:count])
