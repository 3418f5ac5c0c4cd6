"""The IL-CBF controller of chapter 4 (methods/ilcbf.py): symbolic identities, the lidar, the exact QP
fallback (against qpOASES and its C twin), the sensor-horizon rule (4.6), and degenerate scans /
infeasible QPs through the closed-loop controller step in Python and in the generated C."""
import math
import subprocess

import casadi as ca
import numpy as np
import pytest
from cdriver import compile_driver, controller_assignments

import safegen.models as catalogue
from safegen import export, ilcbf, lidar, status
from safegen import qp as sqp
from safegen.errors import DeclarationError, ParameterError
from safegen.models import ch4_ilcbf as M


@pytest.fixture(scope="module")
def outdoor():
    return catalogue.load("ilcbf_outdoor")


# ------------------------------------------------------------------ symbolic identities
def test_ilcbf_terms_match_hand_derivation(outdoor, rng):
    """(4.10) along (4.1): h = eta - F(xi) - d, L_f h = e_eta.v - F'(xi) e_xi.v, L_f^2 h = -2 z2 (e_xi.v)^2,
    L_g L_f h = e_eta - F'(xi) e_xi, and d/dt(L_g L_f h u + L_f^2 h) = -6 z2 (e_xi.v)(e_xi.u) (Rb = 0)."""
    fn = outdoor.controller.kernels("t_")[1]
    for _ in range(50):
        x = rng.uniform(-2, 2, 4)
        a = rng.uniform(-math.pi, math.pi)
        ey = np.array([math.cos(a), math.sin(a)])
        ex = np.array([ey[1], -ey[0]])
        o = rng.uniform(-1, 1, 2)
        z = rng.uniform(-1, 1, 3)
        d = 0.05
        h, Lfh, LgLfh, Lf2h, Ra, Rb = (np.asarray(v, float).reshape(-1) for v in
                                       fn(x, np.r_[o, ex, ey], z, d))
        q, v = x[:2] - o, x[2:]
        xi, eta = ex @ q, ey @ q
        Fp = z[1] + 2 * z[2] * xi
        np.testing.assert_allclose(h, eta - (z[0] + z[1] * xi + z[2] * xi * xi) - d, atol=1e-12)
        np.testing.assert_allclose(Lfh, ey @ v - Fp * (ex @ v), atol=1e-12)
        np.testing.assert_allclose(Lf2h, -2 * z[2] * (ex @ v) ** 2, atol=1e-12)
        np.testing.assert_allclose(LgLfh, ey - Fp * ex, atol=1e-12)
        np.testing.assert_allclose(Ra, -6 * z[2] * (ex @ v) * ex, atol=1e-12)
        np.testing.assert_allclose(Rb, 0.0, atol=1e-12)


def test_gdclf_identities(outdoor, rng):
    """V of (4.11) with the velocity reference; k_v = 0 is the printed v_d = 0, where L_g V = 0 at rest."""
    fn = outdoor.controller.kernels("t_")[2]
    P = np.array([25, 12.5, 12.5, 25.0])
    Q = np.array([50, 25, 25, 50.0])
    for _ in range(20):
        x = rng.uniform(-2, 2, 4)
        sg = rng.uniform(-2, 2, 2)
        V, LfV, LgV = (np.asarray(v, float).reshape(-1) for v in fn(x, sg, P, Q, 1.0, 1.0))
        e = x[:2] - sg
        vd = -e / math.sqrt(1 + e @ e)
        s = x[2:] - vd
        Pm, Qm = P.reshape(2, 2), Q.reshape(2, 2)
        np.testing.assert_allclose(V, e @ Pm @ e + s @ Qm @ s, rtol=1e-12)
        np.testing.assert_allclose(LgV, 2 * Qm @ s, rtol=1e-12, atol=1e-12)
        eps = 1e-6   # L_f V = dV/dp . v (finite differences)
        fd = sum((np.asarray(fn(x + eps * np.r_[np.eye(2)[i], 0, 0], sg, P, Q, 1.0, 1.0)[0]).item()
                  - np.asarray(fn(x - eps * np.r_[np.eye(2)[i], 0, 0], sg, P, Q, 1.0, 1.0)[0]).item()) / (2 * eps)
                 * x[2 + i] for i in range(2))
        np.testing.assert_allclose(LfV, fd, rtol=1e-6, atol=1e-6)
    _, _, LgV0 = fn(np.r_[3.0, 1.0, 0.0, 0.0], [0.0, 0.0], P, Q, 0.0, 1.0)
    assert np.all(np.asarray(LgV0) == 0.0)     # the printed CLF has no authority at v = 0
    _, _, LgV1 = fn(np.r_[3.0, 1.0, 0.0, 0.0], [0.0, 0.0], P, Q, 1.0, 1.0)
    assert np.linalg.norm(np.asarray(LgV1)) > 10.0


# ------------------------------------------------------------------------------ lidar
def test_mapped_lidar_equals_unrolled_and_numeric_ray_casting(outdoor, rng):
    fn = outdoor.sensor.function("s", outdoor.plant)
    seed, p0, pd, x = ca.SX.sym("seed"), ca.SX.sym("p0", 2), ca.SX.sym("pd", 2), ca.SX.sym("x", 4)
    w = ca.SX.sym("w", 3 * M.N_BEAMS)
    sc = lidar.outdoor_field(M.OUTDOOR_FIELD, seed, p0, pd)
    unrolled = ca.Function("g", [x, seed, p0, pd, w], [sc.scan(x[:2], M.N_BEAMS, 4.0, w, 0.005, 2.5, 0.5)])
    hits = 0
    for s in (1, 7):
        circles = lidar.field_numeric(M.OUTDOOR_FIELD, s, [2, 4], [10, 10])
        for _ in range(5):
            xx = np.r_[rng.uniform(0, 12, 2), 0.0, 0.0]
            ww = rng.standard_normal(3 * M.N_BEAMS)
            sp = np.r_[s, 4.0, 0.005, 2.5, 0.5, 2, 4, 10, 10]
            a = np.asarray(fn(0, xx, [0, 0], np.zeros(0), sp, ww)).reshape(-1)
            assert np.array_equal(a[:4], xx)
            np.testing.assert_array_equal(a[4:], np.asarray(unrolled(xx, s, [2, 4], [10, 10], ww)).reshape(-1))
            # noise-free: the independent numeric ray caster of ilcbf.scan
            clean = np.asarray(fn(0, xx, [0, 0], np.zeros(0), np.r_[s, 4.0, 0.0, 99.0, 0.5, 2, 4, 10, 10],
                                  np.zeros(3 * M.N_BEAMS))).reshape(-1)[4:]
            inside = np.any(np.hypot(*(xx[:2, None] - circles[circles[:, 3] > 0.5, :2].T)) <= circles[circles[:, 3] > 0.5, 2])
            if inside:
                continue
            ref = []
            for d in lidar.beam_dirs(M.N_BEAMS):
                r = min([ilcbf.ray_circle(xx[:2], d, c[:2], c[2]) for c in circles if c[3] > 0.5] + [4.0])
                ref.append(r)
            np.testing.assert_allclose(clean, ref, atol=1e-12)
            hits += int(np.sum(clean < 4.0))
    assert hits > 20


def test_field_is_passable_and_seeded():
    a = lidar.field_numeric(M.OUTDOOR_FIELD, 1, [2, 4], [10, 10])
    b = lidar.field_numeric(M.OUTDOOR_FIELD, 2, [2, 4], [10, 10])
    assert not np.array_equal(a, b)
    for C in (a, b):
        C = C[C[:, 3] > 0.5]
        assert 25 <= len(C) <= 45
        d = np.hypot(C[:, None, 0] - C[None, :, 0], C[:, None, 1] - C[None, :, 1]) - C[:, None, 2] - C[None, :, 2]
        np.fill_diagonal(d, np.inf)
        assert d.min() >= M.OUTDOOR_FIELD.min_gap - 1e-12 > 0.3
        assert np.all(np.hypot(C[:, 0] - 2, C[:, 1] - 4) > C[:, 2] + 0.6)


def test_box_signed_distance_and_rays():
    p = ca.SX.sym("p", 2)
    f = ca.Function("f", [p], [lidar.sd_box(p, (1.0, 1.0), (0.5, 0.25))])
    assert float(f([1.0, 1.0])) == -0.25 and abs(float(f([2.0, 1.0])) - 0.5) < 1e-15
    assert abs(float(f([2.0, 2.0])) - math.hypot(0.5, 0.75)) < 1e-15
    g = ca.Function("g", [p], [lidar.ray_box(p, (1.0, 1e-17), (1.0, 1.0), (0.5, 0.25), 4.0)])
    assert abs(float(g([0.0, 1.0])) - 0.5) < 1e-15 and float(g([0.0, 2.0])) == 4.0 and float(g([1.0, 1.0])) == 0.0


# ---------------------------------------------------------------- exact QP fallback
def _random_qp(rng, nz, nrow):
    Mx = rng.uniform(-1, 1, (nz, nz))
    H = Mx @ Mx.T + 0.1 * np.eye(nz)
    g = rng.uniform(-2, 2, nz)
    A = rng.uniform(-1, 1, (nrow, nz))
    lbx, ubx = -rng.uniform(0.2, 1, nz), rng.uniform(0.2, 1, nz)
    lb = A @ (lbx + (ubx - lbx) * rng.uniform(0, 1, nz)) - rng.uniform(-0.3, 0.5, nrow)
    A, lb, _ = sqp.normalise_rows(A, lb)
    return H, g, A, lb, lbx, ubx


def test_enumeration_matches_qpoases(rng):
    """The exact enumeration (qp.solve_enum) against an independent active-set solver (qpOASES):
    same feasibility verdict, same minimiser, on random 2- and 3-variable QPs."""
    feasible = infeasible = 0
    for it in range(200):
        nz = 2 + it % 2
        H, g, A, lb, lbx, ubx = _random_qp(rng, nz, 5)
        z, ok = sqp.solve_enum(H, g, A, lb, lbx, ubx)
        S = ca.conic("r", "qpoases", {"h": ca.Sparsity.dense(nz, nz), "a": ca.Sparsity.dense(5, nz)},
                     {"printLevel": "none", "error_on_fail": False})
        r = S(h=H, g=g, a=A, lba=lb, uba=np.inf, lbx=lbx, ubx=ubx)
        assert ok == S.stats()["success"], it
        if ok:
            feasible += 1
            np.testing.assert_allclose(z, np.asarray(r["x"]).reshape(-1), atol=1e-8)
            assert sqp.max_violation(A, lb, np.full(5, np.inf), lbx, ubx, z) <= 1e-9
        else:
            infeasible += 1
            assert np.all(z == 0.0)
    assert feasible > 50 and infeasible > 30


def test_enumeration_solves_what_qrqp_does_not(rng):
    """On the QPs where qrqp does not converge the enumeration still gives the exact solution."""
    fn = sqp.SafetyQP(2, 2).function("qp")
    rescued = 0
    for _ in range(300):
        H, g, A, lb, lbx, ubx = _random_qp(rng, 2, 2)
        z, flag = sqp.solve(fn, H, g, A, lb, np.full(2, np.inf), lbx, ubx)
        ze, ok = sqp.solve_enum(H, g, A, lb, lbx, ubx)
        if flag != 0 and ok:
            rescued += 1
            assert sqp.max_violation(A, lb, np.full(2, np.inf), lbx, ubx, ze) <= 1e-9
        elif flag == 0:
            np.testing.assert_allclose(z, ze, atol=1e-8)
    assert rescued >= 1


ENUM_PROGRAM = r"""
#include <math.h>
#include <stdbool.h>
#include <stdio.h>
#define ENUM_PIVOT {{ pivot }}
{{ cbf.qp_enum("sg_", 3, 16) }}
static sg_enum_work_t e;
int main(void) {
    int n, c, nz, nrow, i;
    double H[9], g[3], A[48], lba[16], lbx[3], ubx[3], z[3];
    if (scanf("%d", &n) != 1) return 2;
    for (c = 0; c < n; ++c) {
        bool ok;
        if (scanf("%d %d", &nz, &nrow) != 2) return 2;
        for (i = 0; i < nz * nz; ++i) if (scanf("%lf", &H[i]) != 1) return 2;
        for (i = 0; i < nz; ++i) if (scanf("%lf", &g[i]) != 1) return 2;
        for (i = 0; i < nz * nrow; ++i) if (scanf("%lf", &A[i]) != 1) return 2;
        for (i = 0; i < nrow; ++i) if (scanf("%lf", &lba[i]) != 1) return 2;
        for (i = 0; i < nz; ++i) if (scanf("%lf %lf", &lbx[i], &ubx[i]) != 2) return 2;
        ok = sg_qp_enum(nz, nrow, H, g, A, lba, lbx, ubx, {{ tol }}, &e, z);
        printf("%d", ok ? 1 : 0);
        for (i = 0; i < nz; ++i) printf(" %.17g", z[i]);
        printf("\n");
    }
    return 0;
}
"""


def test_enumeration_c_twin_matches_python(tmp_path, rng):
    env = export.environment()
    src = env.from_string('{% import "cbf.j2" as cbf %}' + ENUM_PROGRAM).render(pivot=repr(sqp.ENUM_PIVOT),
                                                                               tol=repr(sqp.ENUM_TOL))
    (tmp_path / "e.c").write_text(src)
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wno-unused-function", "-O2",
                    str(tmp_path / "e.c"), "-lm", "-o", str(tmp_path / "e")], check=True)
    cases, lines = [], []
    for it in range(120):
        nz = 2 + it % 2
        nrow = 5
        H, g, A, lb, lbx, ubx = _random_qp(rng, nz, nrow)
        if it % 7 == 0:
            lb[1] = -np.inf      # an inactive row
            ubx[0] = np.inf      # an unbounded variable
        cases.append((H, g, A, lb, lbx, ubx))
        lines.append(f"{nz} {nrow}")
        lines.append(" ".join(repr(float(v)) for v in H.reshape(-1, order="F")))
        lines.append(" ".join(repr(float(v)) for v in g))
        lines.append(" ".join(repr(float(v)) for v in A.reshape(-1, order="F")))
        lines.append(" ".join("-inf" if v == -np.inf else repr(float(v)) for v in lb))
        lines.append(" ".join(f"{float(a)!r} {'inf' if b == np.inf else repr(float(b))}" for a, b in zip(lbx, ubx)))
    out = subprocess.run([str(tmp_path / "e")], input=f"{len(cases)}\n" + "\n".join(lines) + "\n",
                         capture_output=True, text=True, check=True).stdout.splitlines()
    assert len(out) == len(cases)
    n_ok = 0
    for (H, g, A, lb, lbx, ubx), line in zip(cases, out):
        tok = line.split()
        z, ok = sqp.solve_enum(H, g, A, lb, lbx, ubx)
        assert int(tok[0]) == int(ok)
        assert [float(t) for t in tok[1:]] == z.tolist()      # bit for bit
        n_ok += ok
    assert 20 < n_ok < len(cases)


# ------------------------------------------------------------------- declaration (4.6)
def test_sensor_horizon_rule_is_checked(outdoor):
    # (4.6) is a declared domain of il_range (so the generated init checks it too): a ParameterError
    with pytest.raises(ParameterError, match=r"\(4.6\)"):
        outdoor.resolve({"v_max": [3.0, 3.0]})      # D_brake = 18 / 28.3 = 0.64 m > S_r = 0.5 m
    outdoor.resolve({"v_max": [2.5, 2.5]})          # 12.5 / 28.3 = 0.44 m <= 0.5 m
    with pytest.raises(DeclarationError, match="velocity box"):
        outdoor.resolve({"v0": [2.0, 0.0]})
    # the field removes circles near p0, so a start inside an obstacle is only possible in the maze
    with pytest.raises(DeclarationError, match="initial state violates"):
        catalogue.load("ilcbf_maze").resolve({"p0": [8.1, 5.0]})     # inside the wall x in [8, 8.3]


# --------------------------------------------- degenerate scans and infeasible QPs (closed loop step)
R = 4.0


def _wall_scan(dist, n=M.N_BEAMS):
    """Ranges of the lidar at the origin facing a wall x = dist (no noise)."""
    r = []
    for d in lidar.beam_dirs(n):
        r.append(min(dist / d[0], R) if d[0] > 1e-9 else R)
    return np.array(r)


def _cases():
    ref = np.array([10.0, 10.0, 0.0, 0.0])
    empty = np.full(M.N_BEAMS, R)
    two = empty.copy()
    two[40], two[41] = 0.3, 0.31                          # one cluster of 2 points (deg-1 fit)
    outl = empty.copy()
    outl[[0, 18, 36, 54]] = [0.3, 0.25, 0.4, 0.2]         # isolated returns: all outliers for DBSCAN
    return [
        ("empty", np.r_[0.0, 0.0, 1.0, 1.0, empty], ref),
        ("two_points", np.r_[0.0, 0.0, 0.1, 0.05, two], ref),
        ("all_outliers", np.r_[0.0, 0.0, 0.0, 0.0, outl], ref),
        ("infeasible", np.r_[0.0, 0.0, 0.5, 0.0, _wall_scan(0.06)], ref),   # 6 cm from a wall at 0.5 m/s
        ("feasible_wall", np.r_[0.0, 0.0, 0.1, 0.0, _wall_scan(0.4)], ref),
    ]


SMALL_BOX = {"u_max": [1.0, 1.0], "v_max": [0.5, 0.5], "v0": [0.5, 0.5]}


@pytest.fixture(scope="module")
def python_steps(outdoor):
    values = outdoor.resolve(SMALL_BOX)
    out = {}
    for name, meas, ref in _cases():
        rt = outdoor.controller.python_runtime(values)
        assert rt.init() == status.OK
        code, u = rt.step(meas, ref)
        out[name] = (code, u, rt.state, rt.last_fits)
    return values, out


def test_degenerate_scans_python(python_steps):
    values, out = python_steps
    for name in ("empty", "two_points", "all_outliers", "feasible_wall"):
        code, u, s, _ = out[name]
        assert code == status.OK and np.all(np.isfinite(u)), name
        assert s.qp_solver == 0 and s.braking == 0 and np.isfinite(s.V) and np.isfinite(s.nu)
        assert np.all(np.abs(u) <= values["u_max"] * (1 + 1e-12))
    assert out["empty"][2].n_clusters == 0 and out["empty"][2].n_obs == 0
    assert out["all_outliers"][2].n_obs == 4 and out["all_outliers"][2].n_clusters == 0
    code, u, s, fits = out["two_points"]
    assert s.n_clusters == 1 and fits[0].npts == 2 and fits[0].deg == 1 and s.h > 0
    assert out["feasible_wall"][2].n_clusters == 1 and out["feasible_wall"][2].h > 0.3


def test_infeasible_qp_brakes_python(python_steps):
    values, out = python_steps
    code, u, s, _ = out["infeasible"]
    assert code == status.BRAKING and status.advisory(code)
    np.testing.assert_array_equal(u, sqp.braking_command(np.array([0.5, 0.0]), values["u_max"], 0.1))
    assert u[0] == -1.0 and u[1] == 0.0 and s.braking == 1 and s.braking_count == 1 and s.qp_solver == -1
    assert s.n_clusters == 1 and np.isfinite(s.h) and s.h < 0.02


DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "ilcbf_outdoor_controller.h"
static ilcbf_outdoor_params_t P;
static ilcbf_outdoor_state_t S, S0;
int main(void) {
    double meas[ILCBF_OUTDOOR_NMEAS], ref[4], cmd[2];
    int n, c, i, st;
%(assign)s
    P.control_period = 0.1;
    if (scanf("%%d", &n) != 1) return 2;
    for (c = 0; c < n; ++c) {
        for (i = 0; i < ILCBF_OUTDOOR_NMEAS; ++i) if (scanf("%%lf", &meas[i]) != 1) return 2;
        for (i = 0; i < 4; ++i) if (scanf("%%lf", &ref[i]) != 1) return 2;
        if (ilcbf_outdoor_init(&P, &S) != 0) return 3;
        st = ilcbf_outdoor_step(&P, &S, meas, ref, cmd);
        printf("%%d %%.17g %%.17g %%d %%d %%d %%ld %%.17g %%d\n", st, cmd[0], cmd[1], S.n_clusters, S.n_obs, S.qp_solver,
               S.braking_count, S.h, isfinite(S.V) && isfinite(S.nu));
        memcpy(&S0, &S, sizeof(S));
        meas[3] = NAN;
        st = ilcbf_outdoor_step(&P, &S, meas, ref, cmd);
        printf("nan %%d %%d\n", st, !memcmp(&S0, &S, sizeof(S)));
    }
    return 0;
}
"""


def test_generated_c_same_on_degenerate_and_infeasible(outdoor, python_steps, tmp_path):
    values, out = python_steps
    exe = compile_driver(outdoor, DRIVER % {"assign": controller_assignments(outdoor, values)}, tmp_path / "gen")
    cases = _cases()
    text = f"{len(cases)}\n" + "\n".join(" ".join(repr(float(v)) for v in np.r_[m, r]) for _, m, r in cases) + "\n"
    res = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True).stdout.splitlines()
    for k, (name, _, _) in enumerate(cases):
        tok = res[2 * k].split()
        code, u, s, _ = out[name]
        assert int(tok[0]) == code, name
        assert [float(tok[1]), float(tok[2])] == u.tolist(), name         # bit for bit
        assert (int(tok[3]), int(tok[4]), int(tok[5]), int(tok[6])) == (s.n_clusters, s.n_obs, s.qp_solver,
                                                                         s.braking_count), name
        assert float(tok[7]) == s.h and tok[8] == "1"
        assert res[2 * k + 1].split() == ["nan", str(status.NONFINITE_INPUT), "1"]


def test_select_subgoal_memory_excludes_visited_points():
    """Algorithm 3 extension: without memory the printed rule (nearest free point to p_d); a remembered
    subgoal excludes candidates within the radius and the far end of a free segment becomes eligible;
    everything excluded -> the printed rule's choice; the goal-visibility distance is always the printed one."""
    from safegen.methods.ilcbf import select_subgoal

    p, pd = np.array([0.0, 0.0]), np.array([10.0, 0.0])
    dirs = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])    # east (blocked), north, west
    r = np.array([0.35, 4.0, 4.0])                             # east: free length 0.05 m
    best, c, d2, fd2 = select_subgoal(p, pd, r, dirs, 4.0, 0.3)
    assert best == 0 and np.allclose(c, [0.05, 0.0]) and d2 == fd2    # printed rule: the trap
    mem = np.array([[0.0, 0.0]])
    best, c, d2, fd2 = select_subgoal(p, pd, r, dirs, 4.0, 0.3, mem, 2.5)
    assert best == 1 and np.allclose(c, [0.0, 4.0])                   # far end of the north segment
    assert np.isclose(d2, 116.0) and np.isclose(fd2, 9.95 ** 2)
    best, c, d2, fd2 = select_subgoal(p, pd, r, dirs, 4.0, 0.3, mem, 5.0)   # all excluded: printed rule
    assert best == 0 and np.allclose(c, [0.05, 0.0])
    assert select_subgoal(p, pd, r, dirs, 4.0, 0.3, mem[:0], 2.5)[0] == 0  # empty memory = printed rule
    # all excluded, fallback least_visited: the candidate whose nearest remembered subgoal is farthest
    # (east 0.05 m from (0, 0); north's far end 0.5 m from (0, 3.5); west's far end 4 m from (0, 0))
    mem2 = np.array([[0.0, 0.0], [0.0, 3.5]])
    assert select_subgoal(p, pd, r, dirs, 4.0, 0.3, mem2, 5.0)[0] == 0                 # printed rule
    best, c, d2, fd2 = select_subgoal(p, pd, r, dirs, 4.0, 0.3, mem2, 5.0, fallback=1)
    assert best == 2 and np.allclose(c, [-4.0, 0.0]) and np.isclose(d2, 196.0) and np.isclose(fd2, 9.95 ** 2)
    # an admissible candidate is chosen as before whatever the fallback
    assert select_subgoal(p, pd, r, dirs, 4.0, 0.3, mem, 2.5, fallback=1)[0] == 1


def test_fov_threshold_sampled_data_sensor_angle():
    """fov_threshold: printed +-il_fov cone; widened by asin(reach / |v|); full circle at rest or once the
    command can reverse the motion within one period (reach >= |v|)."""
    import math
    from safegen.methods.ilcbf import fov_threshold
    half = math.pi / 2
    assert fov_threshold(1.0, 1.0, half, 1e-3, False, 5.0) == (False, math.cos(half))
    assert fov_threshold(0.0, 0.0, half, 1e-3, True, 0.1) == (True, 1.0)
    assert fov_threshold(1.0, 1.0, half, 1e-3, True, 1.0) == (True, 1.0)
    full, c = fov_threshold(4.0, 2.0, math.pi / 4, 1e-3, True, 1.0)
    assert not full and c == pytest.approx(math.cos(math.pi / 4 + math.pi / 6))
    assert fov_threshold(4.0, 2.0, 2.5, 1e-3, True, 1.5) == (True, 1.0)    # 2.5 + asin(0.75) > pi
    assert not fov_threshold(4.0, 2.0, half, 1e-3, True, 1.5)[0]          # pi/2 + asin(0.75) < pi
