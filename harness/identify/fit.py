"""Per-branch friction fits: the paper's eq. 17 and the Coulomb-viscous baseline.

One *branch* is one joint and one velocity direction (the paper's Table 1 row
"joint(+)" or "joint(-)"). Both models are fitted with
``scipy.optimize.least_squares`` to the low-passed friction data, each model
column being evaluated on the raw samples and passed through the same filter
as the data (:class:`BranchRegressor`), so the comparison is like with like.

* eq. 17, tau_f = a qd + b + c exp(-d qd^2) + e sin q + f cos q + g sin 2q + h cos 2q,
  is linear in everything but d. Starting values: a linear least-squares fit
  on a log-spaced grid of d (the cost profile over d); the best grid point is
  refined in all eight coefficients with bounds (a >= 0, d within the grid,
  the rest within +-20x the largest |friction| seen, so an ill-conditioned
  branch cannot run off) and the analytic Jacobian.
* Coulomb-viscous, tau_f = fv qd + fc sgn(qd), is linear; fv >= 0.

Robust outliers are removed by the median absolute deviation (MAD) of the
eq. 17 residual and the branch is refitted (:func:`fit_branch`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from cobot_observer_core.friction import stribeck_fourier_eq17
from scipy.optimize import least_squares

from .data import Part

COEFS = tuple("abcdefgh")
MAD_SIGMA = 1.4826          # MAD -> standard deviation for Gaussian data


class BranchRegressor:
    """Filtered model columns of one branch at its samples (rows), for any d."""

    def __init__(self, parts: list[Part], direction: str):
        self.parts = [p for p in parts if len(p.idx)]
        self.sign = 1.0 if direction == "pos" else -1.0
        self._raw = []
        lin = []
        for p in self.parts:
            w = p.sig.w[0 if self.sign > 0 else 1][:, p.j]
            q, qd = p.sig.q_raw[:, p.j], p.sig.qd_raw[:, p.j]
            self._raw.append((w, qd * qd))
            cols = w[:, None] * np.column_stack([qd, np.ones_like(qd), np.sin(q), np.cos(q),
                                                 np.sin(2 * q), np.cos(2 * q)])
            lin.append(p.columns(cols))
        self.lin = np.vstack(lin)                  # columns a, b, e, f, g, h
        self.y = np.concatenate([p.sig.y[p.idx, p.j] for p in self.parts])
        self.q = np.concatenate([p.sig.q[p.idx, p.j] for p in self.parts])     # filtered
        self.qd = np.concatenate([p.sig.qd[p.idx, p.j] for p in self.parts])
        self._cache: dict[float, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.y)

    def exp_columns(self, ds) -> np.ndarray:
        """Q[w exp(-d qd^2)] for each d (K, len(ds))."""
        ds = np.atleast_1d(np.asarray(ds, dtype=float))
        out = [p.columns(w[:, None] * np.exp(-np.outer(v2, ds))) for p, (w, v2) in zip(self.parts, self._raw)]
        return np.vstack(out)

    def exp_column(self, d: float) -> np.ndarray:
        if d not in self._cache:
            self._cache = {d: self.exp_columns([d])[:, 0]}
        return self._cache[d]

    def exp_derivative(self, d: float) -> np.ndarray:
        """Q[w * d/dd exp(-d qd^2)] = Q[-w qd^2 exp(-d qd^2)]."""
        out = [p.columns(-w * v2 * np.exp(-d * v2)) for p, (w, v2) in zip(self.parts, self._raw)]
        return np.concatenate(out)

    def predict(self, x: np.ndarray, rows=slice(None)) -> np.ndarray:
        a, b, c, d, e, f, g, h = x
        return self.lin[rows] @ np.array([a, b, e, f, g, h]) + c * self.exp_column(float(d))[rows]


@dataclass
class BranchFit:
    """Fitted coefficients of one joint and direction, with quality figures."""

    direction: str                      # "pos" | "neg"
    coef: dict[str, float]              # eq. 17 a..h
    rmse: float                         # eq. 17 RMSE on the kept samples [N*m]
    fc: float                           # Coulomb-viscous: torque = fv qd + s fc
    fv: float
    rmse_cv: float                      # baseline RMSE on the same samples [N*m]
    samples: int                        # samples kept for the fit
    outliers: int                       # dropped by the MAD rule
    stderr: dict[str, float] = field(default_factory=dict)   # eq. 17 standard errors
    velocity_range: tuple[float, float] = (0.0, 0.0)         # |qd| covered [rad/s]
    angle_range: tuple[float, float] = (0.0, 0.0)            # q covered [rad]
    keep: np.ndarray | None = None      # mask over the branch's rows
    pred: np.ndarray | None = None      # filtered eq. 17 at the rows
    pred_cv: np.ndarray | None = None   # filtered baseline at the rows
    confounding: float = 0.0            # canonical correlation of velocity and angle columns (0..1)
    d_at_bound: str | None = None       # "low" | "high" when d ended on its range's edge
    rmse_ref: float | None = None       # a reference model's RMSE on the same samples (--compare)
    pred_ref: np.ndarray | None = None

    @property
    def sign(self) -> float:
        return 1.0 if self.direction == "pos" else -1.0

    def eq17(self, q, qd) -> np.ndarray:
        return stribeck_fourier_eq17(q, qd, *(self.coef[k] for k in COEFS))

    def velocity_part(self, qd) -> np.ndarray:
        c = self.coef
        return c["a"] * qd + c["b"] + c["c"] * np.exp(-c["d"] * qd * qd)

    def fourier_part(self, q) -> np.ndarray:
        c = self.coef
        return c["e"] * np.sin(q) + c["f"] * np.cos(q) + c["g"] * np.sin(2 * q) + c["h"] * np.cos(2 * q)

    def coulomb_viscous(self, qd) -> np.ndarray:
        return self.fv * qd + self.sign * self.fc


def d_grid(v_lo: float, v_hi: float, count: int = 48) -> np.ndarray:
    """d = 1/vs^2 for Stribeck velocities vs log-spaced over [v_lo/2, 3 v_hi].

    Outside that range exp(-d qd^2) is ~0 or ~1 over all data: c is then not
    told apart from b (or from 0), so larger ranges only add ill-conditioning.
    """
    vs = np.geomspace(max(v_lo, 1e-3) / 2.0, 3.0 * max(v_hi, v_lo * 2.0), count)
    return np.sort(1.0 / vs ** 2)


def confounding(R: BranchRegressor, d: float, rows) -> float:
    """Largest canonical correlation between the velocity part and the angle part of eq. 17.

    Columns [qd, exp(-d qd^2)] against [sin q, cos q, sin 2q, cos 2q], both with
    the constant (b) projected out, at the branch's samples. Near 1, some change
    of the velocity curve is matched by an angle function along the recorded
    motion (e.g. one sinusoid or one ramp acceleration, where qd is a function
    of q): the split between a, c, d and e..h is then arbitrary.
    """
    one = R.lin[rows, 1]
    V = np.column_stack([R.lin[rows, 0], R.exp_column(d)[rows]])
    F = R.lin[rows, 2:6]

    def basis(X):
        X = X - np.outer(one, one @ X) / (one @ one)
        U, sv, _ = np.linalg.svd(X, full_matrices=False)
        return U[:, sv > 1e-9 * max(sv[0], 1e-300)]
    BV, BF = basis(V), basis(F)
    if BV.shape[1] == 0 or BF.shape[1] == 0:
        return 1.0
    return float(min(1.0, np.linalg.svd(BV.T @ BF, compute_uv=False)[0]))


def _profile_costs(L, E, y) -> np.ndarray:
    """Least-squares cost of [L, E[:, g]] x = y for every column g of E (one QR of L)."""
    Q, _ = np.linalg.qr(L)
    ry = y - Q @ (Q.T @ y)
    RE = E - Q @ (Q.T @ E)
    nn = np.einsum("ij,ij->j", RE, RE)
    proj = RE.T @ ry
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.where(nn > 1e-12 * max(float(nn.max()), 1e-300), proj ** 2 / nn, 0.0)
    return float(ry @ ry) - gain


def _lin_solve(A, y):
    x, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = A @ x - y
    return x, float(r @ r)


def fit_eq17(R: BranchRegressor, rows: np.ndarray, v_lo: float):
    """Fit eq. 17 on the given rows; returns (x = a..h, standard errors, residual, d range)."""
    y = R.y[rows]
    speed = np.abs(R.qd[rows])
    grid = d_grid(max(v_lo, float(speed.min())), float(speed.max()))
    E = R.exp_columns(grid)[rows]
    L = R.lin[rows]
    i = int(np.argmin(_profile_costs(L, E, y)))
    xl, _ = _lin_solve(np.column_stack([L, E[:, i]]), y)     # a b e f g h c
    x0 = np.array([xl[0], xl[1], xl[6], grid[i], *xl[2:6]])
    big = 20.0 * max(float(np.max(np.abs(y))), 1e-6)
    lo = np.array([0.0, -big, -big, grid[0], -big, -big, -big, -big])
    hi = np.array([np.inf, big, big, grid[-1], big, big, big, big])
    x0 = np.clip(x0, lo, hi)

    def resid(x):
        return R.predict(x, rows) - y

    def jac(x):
        d = float(x[3])
        Ec = R.exp_column(d)[rows]
        dE = R.exp_derivative(d)[rows]
        return np.column_stack([L[:, 0], L[:, 1], Ec, x[2] * dE, L[:, 2], L[:, 3], L[:, 4], L[:, 5]])

    sol = least_squares(resid, x0, jac=jac, bounds=(lo, hi), x_scale="jac", method="trf",
                        tr_solver="lsmr")
    return sol.x, _stderr(sol, len(y)), sol.fun, (grid[0], grid[-1])


def _stderr(sol, n: int) -> dict[str, float]:
    """Standard errors from the Jacobian at the solution (s^2 (J^T J)^-1)."""
    J = sol.jac
    dof = max(n - J.shape[1], 1)
    s2 = float(sol.fun @ sol.fun) / dof
    cov = np.linalg.pinv(J.T @ J) * s2
    return dict(zip(COEFS, map(float, np.sqrt(np.clip(np.diag(cov), 0.0, None)))))


def fit_coulomb_viscous(R: BranchRegressor, rows: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Fit fv qd + sign*fc (fv >= 0) through the same filter; returns (fc, fv, residual)."""
    A = np.column_stack([R.lin[rows, 0], R.sign * R.lin[rows, 1]])
    y = R.y[rows]
    x0, *_ = np.linalg.lstsq(A, y, rcond=None)
    x0[0] = max(x0[0], 0.0)
    sol = least_squares(lambda x: A @ x - y, x0, bounds=([0.0, -np.inf], [np.inf, np.inf]), method="trf")
    fv, fc = map(float, sol.x)
    return fc, fv, sol.fun


def mad_outliers(r: np.ndarray, k: float) -> np.ndarray:
    """True where |r - median| > k * MAD-sigma (no outliers if the MAD is 0)."""
    med = np.median(r)
    s = MAD_SIGMA * np.median(np.abs(r - med))
    if not s > 0:
        return np.zeros(len(r), dtype=bool)
    return np.abs(r - med) > k * s


def rms(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def fit_branch(direction: str, parts: list[Part], *, mad_k: float = 5.0, v_lo: float = 0.0,
               passes: int = 3) -> BranchFit:
    """Fit both models to one branch, dropping MAD outliers of the eq. 17 residual."""
    R = BranchRegressor(parts, direction)
    keep = np.ones(len(R), dtype=bool)
    for _ in range(passes):
        x, se, r, d_range = fit_eq17(R, keep, v_lo)
        new = keep & ~mad_outliers(R.predict(x) - R.y, mad_k) if mad_k > 0 else keep
        if new.sum() == keep.sum() or new.sum() < 10:
            break
        keep = new
    else:
        x, se, r, d_range = fit_eq17(R, keep, v_lo)
    fc, fv, rcv = fit_coulomb_viscous(R, keep)
    speed = np.abs(R.qd[keep])
    pred_cv = R.lin[:, 0] * fv + R.sign * R.lin[:, 1] * fc
    edge = ("low" if x[3] <= d_range[0] * (1 + 1e-6) else
            "high" if x[3] >= d_range[1] * (1 - 1e-6) else None)
    return BranchFit(direction, dict(zip(COEFS, map(float, x))), rms(r), fc, fv, rms(rcv),
                     int(keep.sum()), int(len(R) - keep.sum()), se,
                     (float(speed.min()), float(speed.max())),
                     (float(R.q[keep].min()), float(R.q[keep].max())), keep, R.predict(x), pred_cv,
                     confounding(R, float(x[3]), keep), edge)
