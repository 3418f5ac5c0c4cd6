"""Simulated 2-D lidar and scenario geometry for the IL-CBF scenarios (Sec. 4.6.2, 4.6.3), as CasADi.

The lidar is part of the *plant side* of the pipeline: ``spec.Sensor`` evaluates it in both simulators
(generated C in the harness, the CasADi VM in the Python reference), bit-identically, and the
controller receives ``[x; r_0 .. r_{N-1}]`` -- the state (perfect localisation, Sec. 4.1.1) and N
ranges.  Everything here is an SX expression of the robot position and scenario parameters:

* **Beams** ``theta_i = -pi + 2 pi i / N`` in the world frame (the full circle of the GD-CLF lidar,
  S_theta = [-pi, pi], range ``R`` = S_r = 4 m of Table 4.2).  The IL-CBF's narrower sector
  (S_theta = [-pi/2, pi/2] around the heading, S_r = 0.5 m) is a *selection* the controller makes from
  the same scan (``methods/ilcbf.py``).
* **Ray casting** against circles (:func:`ray_circle`) and axis-aligned boxes (:func:`ray_box`, slab
  method; the maze walls and any rectangular polygon).  A robot inside an obstacle reads range 0.
  No return within R reads R.
* **Noise** (Sec. 4.2, (4.7)): a return r < R becomes ``clip(r + sigma w_1, 0, R)``; with ``w_2 >
  outlier_z`` (a standard-normal draw: probability 1 - Phi(outlier_z) per beam) the beam reads an
  outlier ``outlier_range exp(-w_3^2 / 2)`` in (0, outlier_range] instead.  Three standard normals per
  beam per sample (``spec.Sensor.noise``, seeded, identical in C and Python).
* **Signed distance** to the nearest obstacle (:func:`signed_distance`): the true barrier of the
  ``min_barrier`` monitor (negative inside an obstacle), evaluated on every RK4 sub-step.
* **Seeded outdoor field** (:func:`outdoor_field`): circles on a jittered lattice whose presence,
  jitter and radius come from the Park-Miller generator ``s <- 16807 s mod (2^31 - 1)`` evaluated in
  doubles -- every intermediate is an integer below 2^53, the remainder is exact (``_mod_exact``), so the field is the
  same in C and Python for any integer seed.  Lattice pitch, jitter and radius bound make every gap
  between two circles at least ``pitch - 2 jitter - 2 r_max`` wide (passable by construction);
  circles within a clearance of p0 or p_d are removed (a masked circle is no obstacle at all).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

#: Park-Miller "minimal standard" generator (exact in doubles: 16807 * (2^31 - 1) < 2^53)
PM_A = 16807.0
PM_M = 2147483647.0
#: range value standing for "farther than anything": larger than any scene
FAR = 1e6


def beam_angles(n: int) -> list[float]:
    """theta_i = -pi + 2 pi i / n (world frame), the same formula in sensor and controller."""
    return [-math.pi + (2.0 * math.pi / n) * i for i in range(n)]


def beam_dirs(n: int) -> np.ndarray:
    """Unit beam directions (n x 2): math.cos/math.sin (the C library's, as in the generated code)."""
    return np.array([[math.cos(a), math.sin(a)] for a in beam_angles(n)])


# ---------------------------------------------------------------- primitives (SX)
def ray_circle(p: ca.SX, d, c: ca.SX, r, present, R) -> ca.SX:
    """Range along the unit ray p + s d to the circle (c, r): 0 inside, R if no hit within R or absent."""
    fx, fy = p[0] - c[0], p[1] - c[1]
    b = fx * d[0] + fy * d[1]
    cc = fx * fx + fy * fy - r * r
    disc = b * b - cc
    s1 = -b - ca.sqrt(ca.fmax(disc, 0.0))
    hit = ca.logic_and(disc >= 0, b < 0)
    s = ca.if_else(cc <= 0, 0.0, ca.if_else(hit, s1, FAR))
    s = ca.if_else(present > 0.5, s, FAR)
    return ca.fmin(s, R)


def ray_box(p: ca.SX, d, c, hw, R) -> ca.SX:
    """Range along the unit ray to the axis-aligned box (centre c, half widths hw) by the slab method."""
    tx1 = (c[0] - hw[0] - p[0]) / d[0]
    tx2 = (c[0] + hw[0] - p[0]) / d[0]
    ty1 = (c[1] - hw[1] - p[1]) / d[1]
    ty2 = (c[1] + hw[1] - p[1]) / d[1]
    tmin = ca.fmax(ca.fmin(tx1, tx2), ca.fmin(ty1, ty2))
    tmax = ca.fmin(ca.fmax(tx1, tx2), ca.fmax(ty1, ty2))
    hit = ca.logic_and(tmax >= tmin, tmax >= 0)
    s = ca.if_else(hit, ca.fmax(tmin, 0.0), FAR)
    return ca.fmin(s, R)


def sd_circle(p, c, r, present) -> ca.SX:
    return ca.if_else(present > 0.5, ca.sqrt((p[0] - c[0]) ** 2 + (p[1] - c[1]) ** 2) - r, FAR)


def sd_box(p, c, hw) -> ca.SX:
    qx = ca.fabs(p[0] - c[0]) - hw[0]
    qy = ca.fabs(p[1] - c[1]) - hw[1]
    ox, oy = ca.fmax(qx, 0.0), ca.fmax(qy, 0.0)
    return ca.sqrt(ox * ox + oy * oy) + ca.fmin(ca.fmax(qx, qy), 0.0)


# ---------------------------------------------------------------------- scene
@dataclass(frozen=True)
class Scene:
    """Obstacles as SX: circles (cx, cy, r, present) and boxes (cx, cy, hx, hy)."""

    circles: tuple = ()
    boxes: tuple = ()

    def signed_distance(self, p: ca.SX) -> ca.SX:
        """True barrier: signed distance from p to the nearest obstacle (< 0 inside)."""
        vals = [sd_circle(p, (c[0], c[1]), c[2], c[3]) for c in self.circles]
        vals += [sd_box(p, (b[0], b[1]), (b[2], b[3])) for b in self.boxes]
        out = vals[0]
        for v in vals[1:]:
            out = ca.fmin(out, v)
        return out

    def true_ranges(self, p: ca.SX, n: int, R) -> list[ca.SX]:
        out = []
        for d in beam_dirs(n):
            r = R
            for c in self.circles:
                r = ca.fmin(r, ray_circle(p, d, (c[0], c[1]), c[2], c[3], R))
            for b in self.boxes:
                r = ca.fmin(r, ray_box(p, d, (b[0], b[1]), (b[2], b[3]), R))
            out.append(r)
        return out

    def scan(self, p: ca.SX, n: int, R, w: ca.SX, sigma, outlier_z, outlier_range) -> ca.SX:
        """Measured ranges (module docstring); w has 3 n standard normals."""
        out = []
        for i, r in enumerate(self.true_ranges(p, n, R)):
            noisy = ca.if_else(r < R, ca.fmin(ca.fmax(r + sigma * w[i], 0.0), R), R)
            out.append(ca.if_else(w[n + i] > outlier_z, outlier_range * ca.exp(-0.5 * w[2 * n + i] ** 2), noisy))
        return ca.vertcat(*out)


# ---------------------------------------------------------------- seeded field
@dataclass(frozen=True)
class FieldSpec:
    """Jittered-lattice circle field: cells of ``pitch`` from ``origin``, ``nx`` x ``ny`` cells."""

    origin: tuple = (0.0, 0.0)
    nx: int = 8
    ny: int = 8
    pitch: float = 1.5
    jitter: float = 0.1
    r_min: float = 0.2
    r_max: float = 0.45
    density: float = 0.6
    clearance: float = 0.6

    @property
    def min_gap(self) -> float:
        """Smallest surface gap between two circles of the field (by construction)."""
        return self.pitch - 2.0 * self.jitter - 2.0 * self.r_max


def _mod_exact(a, m):
    """a mod m for integers 0 <= a < 2^53 stored in doubles, exactly: q = floor(a / m) may be off by one
    where a / m rounds across an integer; m q and a - m q are exact, and one correction step fixes q."""
    r = a - m * ca.floor(a / m)
    r = ca.if_else(r < 0, r + m, r)
    return ca.if_else(r >= m, r - m, r)


def _pm_next(s):
    return _mod_exact(PM_A * s, PM_M)


def outdoor_field(spec: FieldSpec, seed: ca.SX, p0: ca.SX, pd: ca.SX) -> Scene:
    """Circles (cx, cy, r, present) of the seeded field (module docstring), SX in seed, p0, p_d."""
    s = _mod_exact(ca.fabs(ca.floor(seed)), PM_M - 1.0) + 1.0   # Park-Miller state in [1, M - 1]
    for _ in range(3):                                           # decorrelate neighbouring seeds
        s = _pm_next(s)
    circles = []
    for j in range(spec.ny):
        for i in range(spec.nx):
            u = []
            for _ in range(4):
                s = _pm_next(s)
                u.append(s / PM_M)
            cx = spec.origin[0] + (i + 0.5) * spec.pitch + spec.jitter * (2.0 * u[1] - 1.0)
            cy = spec.origin[1] + (j + 0.5) * spec.pitch + spec.jitter * (2.0 * u[2] - 1.0)
            r = spec.r_min + (spec.r_max - spec.r_min) * u[3]
            d0 = ca.sqrt((cx - p0[0]) ** 2 + (cy - p0[1]) ** 2)
            dg = ca.sqrt((cx - pd[0]) ** 2 + (cy - pd[1]) ** 2)
            present = ca.if_else(ca.logic_and(u[0] < spec.density,
                                              ca.logic_and(d0 > r + spec.clearance, dg > r + spec.clearance)),
                                 1.0, 0.0)
            circles.append((cx, cy, r, present))
    return Scene(circles=tuple(circles))


def field_numeric(spec: FieldSpec, seed: int, p0, pd) -> np.ndarray:
    """The field's circles as numbers (rows cx, cy, r, present) -- for plots, tests and validation."""
    sd = ca.SX.sym("seed")
    a = ca.SX.sym("p0", 2)
    b = ca.SX.sym("pd", 2)
    sc = outdoor_field(spec, sd, a, b)
    fn = ca.Function("field", [sd, a, b], [ca.vertcat(*[ca.vertcat(*c) for c in sc.circles])])
    return np.asarray(fn(float(seed), np.asarray(p0, float), np.asarray(pd, float)), float).reshape(-1, 4)


def boxes_from_walls(walls) -> tuple:
    """Walls (x0, y0, x1, y1) of an axis-aligned rectangle -> (cx, cy, hx, hy)."""
    out = []
    for x0, y0, x1, y1 in walls:
        out.append((0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * abs(x1 - x0), 0.5 * abs(y1 - y0)))
    return tuple(out)


# ------------------------------------------------ the sensor as a looped (mapped) Function
def _ray_kernels():
    p, d, ob = ca.SX.sym("p", 2), ca.SX.sym("d", 2), ca.SX.sym("ob", 4)
    R = ca.SX.sym("R")
    rc = ca.Function("lidar_ray_circle", [p, d, ob, R], [ray_circle(p, d, ob[0:2], ob[2], ob[3], R)])
    rb = ca.Function("lidar_ray_box", [p, d, ob, R], [ray_box(p, d, ob[0:2], ob[2:4], R)])
    return rc, rb


def _noisy(r, R, w, sigma, outlier_z, outlier_range):
    noisy = ca.if_else(r < R, ca.fmin(ca.fmax(r + sigma * w[0], 0.0), R), R)
    return ca.if_else(w[1] > outlier_z, outlier_range * ca.exp(-0.5 * w[2] * w[2]), noisy)


def noise_columns(w, n_beams: int):
    """The 3 N noise draws of one scan as a 3 x N matrix: column i = (w[i], w[N + i], w[2N + i]), the range
    noise, outlier draw and outlier range of beam i (:meth:`Scene.scan`)."""
    return ca.reshape(w, n_beams, 3).T


def noise_function(n_beams: int) -> ca.Function:
    """``(r[N], R, w[3N], sigma, outlier_z, outlier_range) -> measured ranges [N]``: the sensor's noise and
    outliers (module docstring, (4.7)) applied to true ranges ``r`` computed elsewhere (by MuJoCo's ray
    casting: ``plants.mujoco_planar``), with the same draws in the same layout as :func:`sensor_function`."""
    r1, R, w3 = ca.SX.sym("r"), ca.SX.sym("R"), ca.SX.sym("w", 3)
    sig, z, orng = ca.SX.sym("sigma"), ca.SX.sym("z"), ca.SX.sym("orng")
    one = ca.Function("lidar_noise_beam", [r1, R, w3, sig, z, orng], [_noisy(r1, R, w3, sig, z, orng)])
    r, w = ca.MX.sym("r", n_beams), ca.MX.sym("w", 3 * n_beams)
    Rm, sm, zm, om = ca.MX.sym("R"), ca.MX.sym("sigma"), ca.MX.sym("z"), ca.MX.sym("orng")
    out = one.map(n_beams, "serial")(r.T, Rm, noise_columns(w, n_beams), sm, zm, om)
    return ca.Function("lidar_noise", [r, Rm, w, sm, zm, om], [out.T])


def beam_function(n_circles: int, n_boxes: int) -> ca.Function:
    """One beam: (p, d, circles 4 x nc, boxes 4 x nb, R, w 3, sigma, z, orng) -> measured range.

    The obstacles are looped over by ``Function.map`` (serial), so the generated C is a loop."""
    rc, rb = _ray_kernels()
    p, d, R = ca.MX.sym("p", 2), ca.MX.sym("d", 2), ca.MX.sym("R")
    C = ca.MX.sym("C", 4, max(n_circles, 1))
    B = ca.MX.sym("B", 4, max(n_boxes, 1))
    w = ca.MX.sym("w", 3)
    sig, z, orng = ca.MX.sym("sigma"), ca.MX.sym("z"), ca.MX.sym("orng")
    r = R
    if n_circles:
        r = ca.fmin(r, ca.mmin(rc.map(n_circles, "serial")(p, d, C, R)))
    if n_boxes:
        r = ca.fmin(r, ca.mmin(rb.map(n_boxes, "serial")(p, d, B, R)))
    return ca.Function("lidar_beam", [p, d, C, B, R, w, sig, z, orng], [_noisy(r, R, w, sig, z, orng)])


def sensor_function(n_beams: int, nx: int, nu: int, np_: int, n_sp: int, circles_fn: ca.Function | None,
                    n_circles: int, boxes: tuple) -> ca.Function:
    """``(t, x, u, p, sp, w) -> [x; r_0..r_{N-1}]`` with ``sp = [seed, R, sigma, outlier_z, outlier_range, extra]``.

    ``circles_fn(sp) -> 4 x n_circles`` gives the circles from the scenario parameters (the seeded field),
    ``boxes`` are constant (cx, cy, hx, hy).  Beams are looped over by ``map`` too.  The noise vector has
    3 N entries: w[i] range noise, w[N + i] outlier draw, w[2N + i] outlier range of beam i (as
    :meth:`Scene.scan`)."""
    t, x, u = ca.MX.sym("t"), ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    pp, sp, w = ca.MX.sym("p", np_), ca.MX.sym("sp", n_sp), ca.MX.sym("w", 3 * n_beams)
    C = circles_fn(sp) if circles_fn is not None else ca.MX.zeros(4, 1)
    B = ca.DM(np.array(boxes, float).T) if boxes else ca.DM.zeros(4, 1)
    beam = beam_function(n_circles, len(boxes))
    D = ca.DM(beam_dirs(n_beams).T)
    W = noise_columns(w, n_beams)
    r = beam.map(n_beams, "serial")(x[0:2], D, C, B, sp[1], W, sp[2], sp[3], sp[4])
    return ca.Function("lidar_sensor", [t, x, u, pp, sp, w], [ca.vertcat(x, r.T)])
