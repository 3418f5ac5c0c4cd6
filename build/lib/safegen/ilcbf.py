"""Algorithm 2 (IL-CBF online learning) -- the Python reference; the C twin is ``templates/ilcbf.j2``.

Scan points in (world frame, beam order), barriers out: DBSCAN clustering of the boundary points,
then per cluster the M-estimate fit (4.9) of a polynomial boundary and the IL-CBF (4.10)
``h_k = eta - F(xi, zeta_k) - d_safe`` in a cluster frame.  Static bounds: at most ``n_max`` points,
``k_max`` clusters, polynomial degree <= 2 (Phi = [1, x, x^2] of Table 4.2), ``n_irls`` iterations.

Choices where the printed form leaves things open (documented, tested):

* **Frame / non-function boundaries.**  (4.10) needs the boundary to be a function y = F(x).  Each
  cluster is fitted in its own frame with origin at the robot and the eta axis pointing from the
  cluster's centroid to the robot (xi = eta rotated by -90 deg): the boundary part a ray-casting
  sensor sees is a function of the bearing, and in this frame it is a function of xi whenever its
  angular extent seen from the robot is well below 180 deg (true for a 0.5 m horizon and
  clusters split by DBSCAN); the robot is at eta = 0 on the positive side, the obstacle at eta < 0.
  A boundary that still folds over (a corner wrapping around the robot) gets a least-squares
  compromise; ``d_safe`` is subtracted so the learned boundary sits in front of the points.
* **Too few points.**  A cluster of I_k points is fitted with degree min(2, I_k - 1): two points
  give a line, so a 2-point cluster still yields a (half-plane) barrier.  DBSCAN with
  ``min_pts = 2`` makes isolated single returns noise (outliers); a real obstacle seen by one beam
  only is therefore ignored (beam spacing bounds the smallest obstacle that is always seen).
* **Empty scan / all outliers.**  No cluster, no barrier: K = 0 (the QP has no CBF row then).
* **Scale gamma.**  gamma = 1.48 MAD of the residuals of the initial least-squares fit zeta_k0
  (as printed), floored at ``gamma_min`` (MAD = 0 for <= 2 points or an exact fit).
* **Loss.**  The printed rho(r) = c^2/(1 - (1 - (r/c)^2)^3) is read as Tukey's biweight
  rho(r) = c^2/6 (1 - (1 - (r/c)^2)^3) for |r| <= c (c^2/6 beyond), with the printed c = 1.345;
  IRLS weights w = (1 - (r/(c gamma))^2)^2 inside, 0 outside.  A weighted solve that would leave
  fewer than deg + 1 positive weights keeps the previous iterate.
* **Cluster limit and ties.**  With more than ``k_max`` clusters the ``k_max`` nearest to the robot
  (smallest point distance; ties: lower cluster index) are kept.  DBSCAN visits points in beam order
  and assigns a border point to the first cluster that reaches it; C and Python compute every
  distance with the same operations in the same order, so the neighbourhood tests (d^2 <= eps^2)
  agree bit for bit and no tie band is needed.  The median uses an insertion sort in both.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Tukey-biweight tuning constant as printed under (4.9)
C_TUNE = 1.345
#: ridge added to the normal equations of the (weighted) least-squares fits
RIDGE = 1e-9
NOISE = -1


def _d2(a, b) -> float:
    dx = float(a[0]) - float(b[0])
    dy = float(a[1]) - float(b[1])
    return dx * dx + dy * dy


def dbscan(pts: np.ndarray, eps: float, min_pts: int) -> tuple[np.ndarray, int]:
    """DBSCAN [83] in index order: labels (-1 noise, 0.. clusters) and the number of clusters."""
    n = pts.shape[0]
    labels = np.full(n, -2, dtype=int)
    eps2 = eps * eps
    c = 0
    for i in range(n):
        if labels[i] != -2:
            continue
        nb = [j for j in range(n) if _d2(pts[i], pts[j]) <= eps2]
        if len(nb) < min_pts:
            labels[i] = NOISE
            continue
        labels[i] = c
        queued = np.zeros(n, bool)
        queued[i] = True
        queue = []
        for j in nb:
            if not queued[j]:
                queued[j] = True
                queue.append(j)
        head = 0
        while head < len(queue):
            j = queue[head]
            head += 1
            if labels[j] == NOISE:
                labels[j] = c
                continue
            if labels[j] != -2:
                continue
            labels[j] = c
            nbj = [m for m in range(n) if _d2(pts[j], pts[m]) <= eps2]
            if len(nbj) >= min_pts:
                for m in nbj:
                    if not queued[m] and labels[m] in (-2, NOISE):
                        queued[m] = True
                        queue.append(m)
        c += 1
    return labels, c


def limit_clusters(pts: np.ndarray, labels: np.ndarray, nc: int, robot: np.ndarray, k_max: int):
    """Keep the k_max clusters nearest to the robot; relabel them 0..K-1 in cluster order."""
    if nc <= k_max:
        return labels.copy(), nc
    dmin = np.full(nc, np.inf)
    for i in range(pts.shape[0]):
        if labels[i] >= 0:
            d = _d2(pts[i], robot)
            if d < dmin[labels[i]]:
                dmin[labels[i]] = d
    keep = np.zeros(nc, bool)
    for _ in range(k_max):   # selection in a fixed order: smallest distance, ties -> lower index
        best = -1
        for c in range(nc):
            if not keep[c] and (best < 0 or dmin[c] < dmin[best]):
                best = c
        keep[best] = True
    new = np.full(nc, NOISE)
    k = 0
    for c in range(nc):
        if keep[c]:
            new[c] = k
            k += 1
    out = np.array([new[lab] if lab >= 0 else NOISE for lab in labels], dtype=int)
    return out, k_max


def _median(vals: list[float]) -> float:
    a = list(vals)
    for i in range(1, len(a)):   # insertion sort (the C twin's)
        key = a[i]
        j = i - 1
        while j >= 0 and a[j] > key:
            a[j + 1] = a[j]
            j -= 1
        a[j + 1] = key
    n = len(a)
    return a[n // 2] if n % 2 == 1 else 0.5 * (a[n // 2 - 1] + a[n // 2])


def _wls(xi, eta, w, deg) -> np.ndarray | None:
    """(Phi' W Phi + RIDGE I) zeta = Phi' W eta for zeta[0..deg]; Cholesky in the C loop order."""
    m = deg + 1
    A = np.zeros((m, m))
    b = np.zeros(m)
    for i in range(len(xi)):
        phi = [1.0, xi[i], xi[i] * xi[i]]
        for r in range(m):
            b[r] += w[i] * phi[r] * eta[i]
            for s in range(m):
                A[r, s] += w[i] * phi[r] * phi[s]
    for r in range(m):
        A[r, r] += RIDGE
    # Cholesky (common.j2 sg_chol_solve)
    L = np.zeros((m, m))
    for j in range(m):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return None
        d = math.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, m):
            v = A[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / d
    y = np.zeros(m)
    for i in range(m):
        v = b[i]
        for k in range(i):
            v -= L[i, k] * y[k]
        y[i] = v / L[i, i]
    x = np.zeros(m)
    for i in range(m - 1, -1, -1):
        v = y[i]
        for k in range(i + 1, m):
            v -= L[k, i] * x[k]
        x[i] = v / L[i, i]
    out = np.zeros(3)
    out[:m] = x
    return out


@dataclass
class ClusterFit:
    """One learned IL-CBF: frame (origin o, unit axes e_xi, e_eta), zeta (degree <= 2), support."""

    o: np.ndarray
    e_xi: np.ndarray
    e_eta: np.ndarray
    zeta: np.ndarray
    deg: int
    npts: int
    gamma: float
    xi_range: tuple[float, float]
    #: largest eta of the cluster's points: the half-plane F = eta_max has all of them on its far side
    eta_max: float = 0.0

    def h(self, p: np.ndarray, d_safe: float) -> float:
        """(4.10): h = eta - F(xi, zeta) - d_safe at world position p."""
        q = p - self.o
        xi = self.e_xi @ q
        eta = self.e_eta @ q
        return float(eta - (self.zeta[0] + self.zeta[1] * xi + self.zeta[2] * xi * xi) - d_safe)


def fit_cluster(pts: np.ndarray, robot: np.ndarray, degree: int, n_irls: int, gamma_min: float) -> ClusterFit:
    """Frame choice + M-estimate (4.9) by IRLS for one cluster (module docstring)."""
    n = pts.shape[0]
    sx = sy = 0.0
    for i in range(n):
        sx += float(pts[i, 0])
        sy += float(pts[i, 1])
    mx, my = sx / n, sy / n
    dx, dy = float(robot[0]) - mx, float(robot[1]) - my
    nr = math.sqrt(dx * dx + dy * dy)
    if nr > 1e-12:
        ey = np.array([dx / nr, dy / nr])
    else:
        ey = np.array([0.0, 1.0])
    ex = np.array([ey[1], -ey[0]])
    xi = [ex[0] * (float(pts[i, 0]) - robot[0]) + ex[1] * (float(pts[i, 1]) - robot[1]) for i in range(n)]
    eta = [ey[0] * (float(pts[i, 0]) - robot[0]) + ey[1] * (float(pts[i, 1]) - robot[1]) for i in range(n)]
    deg = min(degree, n - 1)
    w = [1.0] * n
    zeta = _wls(xi, eta, w, deg)
    if zeta is None:
        zeta = np.zeros(3)
        zeta[0] = _median(eta)
        deg = 0
    res = [eta[i] - (zeta[0] + zeta[1] * xi[i] + zeta[2] * xi[i] * xi[i]) for i in range(n)]
    med = _median(res)
    gamma = 1.48 * _median([abs(r - med) for r in res])
    if not gamma >= gamma_min:
        gamma = gamma_min
    cg = C_TUNE * gamma
    for _ in range(n_irls):
        npos = 0
        for i in range(n):
            t = res[i] / cg
            w[i] = (1.0 - t * t) * (1.0 - t * t) if abs(res[i]) < cg else 0.0
            if w[i] > 0.0:
                npos += 1
        if npos < deg + 1:
            break
        z = _wls(xi, eta, w, deg)
        if z is None:
            break
        zeta = z
        res = [eta[i] - (zeta[0] + zeta[1] * xi[i] + zeta[2] * xi[i] * xi[i]) for i in range(n)]
    return ClusterFit(o=np.array(robot, float), e_xi=ex, e_eta=ey, zeta=zeta, deg=deg, npts=n, gamma=gamma,
                      xi_range=(min(xi), max(xi)), eta_max=max(eta))


def learn(pts: np.ndarray, robot: np.ndarray, *, eps: float, min_pts: int, k_max: int, degree: int = 2,
          n_irls: int = 10, gamma_min: float = 1e-3) -> tuple[list[ClusterFit], np.ndarray]:
    """Algorithm 2: DBSCAN (line 1), then M-estimate (line 3) and IL-CBF (line 4) per cluster."""
    pts = np.asarray(pts, float).reshape(-1, 2)
    if pts.shape[0] == 0:
        return [], np.zeros(0, int)
    labels, nc = dbscan(pts, eps, min_pts)
    labels, nc = limit_clusters(pts, labels, nc, np.asarray(robot, float), k_max)
    fits = []
    for k in range(nc):
        idx = [i for i in range(pts.shape[0]) if labels[i] == k]
        fits.append(fit_cluster(pts[idx], np.asarray(robot, float), degree, n_irls, gamma_min))
    return fits, labels


# ------------------------------------------------------------ simulated lidar (2-D)
def ray_circle(p, d, c, r) -> float:
    """Distance along the unit ray p + s d to the circle (c, r), or inf (no hit ahead)."""
    fx, fy = p[0] - c[0], p[1] - c[1]
    b = fx * d[0] + fy * d[1]
    cc = fx * fx + fy * fy - r * r
    disc = b * b - cc
    if disc < 0:
        return math.inf
    s = -b - math.sqrt(disc)
    if s >= 0:
        return s
    s = -b + math.sqrt(disc)
    return s if s >= 0 else math.inf


def ray_segment(p, d, a, b) -> float:
    """Distance along the unit ray p + s d to the segment [a, b], or inf."""
    ex, ey = b[0] - a[0], b[1] - a[1]
    den = d[0] * ey - d[1] * ex
    if abs(den) < 1e-15:
        return math.inf
    wx, wy = a[0] - p[0], a[1] - p[1]
    s = (wx * ey - wy * ex) / den
    t = (wx * d[1] - wy * d[0]) / den
    return s if (s >= 0 and 0 <= t <= 1) else math.inf


def scan(p, heading: float, fov: tuple[float, float], n_beams: int, s_r: float, circles=(), segments=(),
         sigma: float = 0.0, p_outlier: float = 0.0, rng: np.random.Generator | None = None):
    """Ranges of an n-beam lidar over [heading + fov0, heading + fov1] (s_r: no return) and the
    world-frame boundary points of the returns (Gaussian range noise, uniform outliers)."""
    rng = rng or np.random.default_rng(0)
    angs = heading + np.linspace(fov[0], fov[1], n_beams)
    rs, pts = [], []
    for a in angs:
        d = (math.cos(a), math.sin(a))
        r = math.inf
        for c in circles:
            r = min(r, ray_circle(p, d, c[:2], c[2]))
        for s in segments:
            r = min(r, ray_segment(p, d, s[:2], s[2:]))
        if r < s_r and sigma > 0:
            r = max(0.0, r + sigma * rng.standard_normal())
        if p_outlier > 0 and rng.uniform() < p_outlier:
            r = rng.uniform(0.0, s_r)
        rs.append(min(r, s_r))
        if r < s_r:
            pts.append((p[0] + r * d[0], p[1] + r * d[1]))
    return np.array(rs), np.array(pts, float).reshape(-1, 2)
