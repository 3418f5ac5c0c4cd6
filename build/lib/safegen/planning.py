"""A simple corridor planner for the chapter-3 quadrotor scenario (Assumption 3.1).

The dissertation plans with reachable sets [69]; this planner is deliberately simple and
checkable.  Obstacles are vertical cylinders (columns) in a seeded field; the planner

1. inflates every column by the clearance ``r_inf = d_q + sqrt(3) eps + margin`` (a quadrotor of
   arm length d_q whose box error |e1_i| < eps keeps its centre within sqrt(3) eps of p_d);
2. runs A* on an 8-connected grid in the horizontal plane over the inflated map;
3. shortens the grid path by line-of-sight shortcuts (a segment is accepted only if its clearance,
   computed exactly against every circle, is >= r_inf);
4. times the polyline: the reference moves along each straight segment with the minimum-jerk
   profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (zero velocity and acceleration at every
   waypoint), so p_d stays exactly on the checked polyline and p_d, p_d', p_d'' are continuous.

The altitude changes linearly with the horizontal arc parameter of each segment.
``reference_expression`` builds p_d(t) as a CasADi expression of the waypoints and segment
times (scenario parameters: a new seed needs no rebuild).
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .errors import DeclarationError


@dataclass(frozen=True)
class Field:
    centres: np.ndarray   # (K, 2)
    radii: np.ndarray     # (K,)


def obstacle_field(seed: int, count: int, x_range, y_range, r_range, keep_clear: list[np.ndarray],
                   clear_radius: float) -> Field:
    """``count`` columns with centres uniform in the box and radii uniform in r_range, none within
    ``clear_radius`` + r of the points in ``keep_clear`` (start, goal)."""
    rng = np.random.default_rng(int(seed))
    cs, rs = [], []
    tries = 0
    while len(cs) < count:
        tries += 1
        if tries > 10000:
            raise DeclarationError(f"cannot place {count} obstacles with seed {seed}")
        c = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
        r = rng.uniform(*r_range)
        if any(np.linalg.norm(c - p[:2]) < r + clear_radius for p in keep_clear):
            continue
        cs.append(c)
        rs.append(r)
    return Field(np.array(cs), np.array(rs))


def segment_clearance(a: np.ndarray, b: np.ndarray, field: Field) -> float:
    """min over the segment [a, b] (horizontal) of the distance to the nearest column surface."""
    d = b - a
    L2 = float(d @ d)
    out = np.inf
    for c, r in zip(field.centres, field.radii):
        t = 0.0 if L2 == 0 else float(np.clip((c - a) @ d / L2, 0.0, 1.0))
        out = min(out, float(np.linalg.norm(a + t * d - c)) - r)
    return out


def astar(start: np.ndarray, goal: np.ndarray, field: Field, inflate: float, bounds, res: float) -> list:
    """8-connected grid A* from start to goal (2-D) avoiding columns inflated by ``inflate``."""
    (x0, x1), (y0, y1) = bounds
    nx, ny = int(round((x1 - x0) / res)) + 1, int(round((y1 - y0) / res)) + 1
    xs, ys = x0 + res * np.arange(nx), y0 + res * np.arange(ny)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    free = np.ones((nx, ny), bool)
    for c, r in zip(field.centres, field.radii):
        free &= np.hypot(X - c[0], Y - c[1]) > r + inflate
    idx = lambda p: (int(round((p[0] - x0) / res)), int(round((p[1] - y0) / res)))
    s, g = idx(start), idx(goal)
    if not (free[s] and free[g]):
        raise DeclarationError("start or goal lies inside an inflated obstacle")
    moves = [(i, j, np.hypot(i, j)) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)]
    dist = {s: 0.0}
    parent = {}
    heap = [(np.hypot(*(np.subtract(g, s))), 0.0, s)]
    while heap:
        _, dcur, cur = heapq.heappop(heap)
        if cur == g:
            break
        if dcur > dist.get(cur, np.inf):
            continue
        for i, j, w in moves:
            nb = (cur[0] + i, cur[1] + j)
            if not (0 <= nb[0] < nx and 0 <= nb[1] < ny) or not free[nb]:
                continue
            nd = dcur + w
            if nd < dist.get(nb, np.inf):
                dist[nb], parent[nb] = nd, cur
                heapq.heappush(heap, (nd + np.hypot(g[0] - nb[0], g[1] - nb[1]), nd, nb))
    if g not in dist:
        raise DeclarationError("no collision-free corridor from start to goal in this obstacle field")
    path = [g]
    while path[-1] != s:
        path.append(parent[path[-1]])
    return [np.array([xs[i], ys[j]]) for i, j in reversed(path)]


def shortcut(path: list, field: Field, inflate: float) -> list:
    """Greedy line-of-sight shortening: from each kept point jump to the farthest visible one."""
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and segment_clearance(path[i], path[j], field) < inflate:
            j -= 1
        out.append(path[j])
        i = j
    return out


def segment_duration(length: float, speed: float, accel: float) -> float:
    """Min-jerk time for a segment of ``length`` with peak speed <= speed and peak acceleration <= accel:
    the profile's peaks are 1.875 L / T and (10 / sqrt(3)) L / T^2."""
    return max(1.875 * length / speed, np.sqrt(10.0 / np.sqrt(3.0) * length / accel), 1e-3)


def plan(start: np.ndarray, goal: np.ndarray, field: Field, inflate: float, bounds, max_waypoints: int,
         speed: float, accel: float = 1.0, hover: float = 0.0,
         res: float = 0.1) -> tuple[np.ndarray, np.ndarray, float]:
    """(waypoints (max_waypoints x 3), segment durations (max_waypoints - 1), min clearance).

    Unused trailing waypoints repeat the goal with segments of duration ``hover`` / count (zero
    length: the reference holds).  Segment times by :func:`segment_duration`.
    """
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    pts2 = shortcut(astar(start[:2], goal[:2], field, inflate, bounds, res), field, inflate)
    pts2[0], pts2[-1] = start[:2], goal[:2]
    clear = min(segment_clearance(a, b, field) for a, b in zip(pts2[:-1], pts2[1:]))
    if clear < inflate - 1e-9:
        raise DeclarationError(f"planned corridor clearance {clear:.3f} m < required {inflate:.3f} m")
    if len(pts2) > max_waypoints:
        raise DeclarationError(f"the plan needs {len(pts2)} waypoints, capacity {max_waypoints}")
    lengths = np.array([np.linalg.norm(b - a) for a, b in zip(pts2[:-1], pts2[1:])])
    s = np.concatenate([[0.0], np.cumsum(lengths)]) / max(lengths.sum(), 1e-12)
    pts = [np.array([p[0], p[1], start[2] + si * (goal[2] - start[2])]) for p, si in zip(pts2, s)]
    wps = np.array(pts + [pts[-1]] * (max_waypoints - len(pts)))
    seg = np.array([segment_duration(float(np.linalg.norm(b - a)), speed, accel) for a, b in zip(wps[:-1], wps[1:])])
    n_pad = max_waypoints - len(pts)
    if n_pad:
        seg[len(pts) - 1:] = max(hover, 1e-3 * n_pad) / n_pad
    return wps, seg, float(clear)


def min_jerk(tau: ca.SX) -> ca.SX:
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def reference_expression(t: ca.SX, waypoints: ca.SX, seg: ca.SX, K: int) -> ca.SX:
    """p_d(t) along the waypoint polyline (``waypoints``: 3K column-major 3 x K; ``seg``: K - 1)."""
    W = ca.reshape(waypoints, 3, K)
    out = W[:, K - 1]
    t_end = ca.sum1(seg)
    # walk the segments backwards so the earliest matching segment wins
    t_starts = [ca.sum1(seg[:j]) if j > 0 else ca.SX(0) for j in range(K - 1)]
    for j in reversed(range(K - 1)):
        tau = ca.fmin(ca.fmax((t - t_starts[j]) / seg[j], 0), 1)
        pj = W[:, j] + min_jerk(tau) * (W[:, j + 1] - W[:, j])
        out = ca.if_else(t < t_starts[j] + seg[j], pj, out)
    return ca.if_else(t >= t_end, W[:, K - 1], out)
