"""The ``link_inertial`` candidate: one link's 10 inertial parameters, fitted physically.

The torque of every joint is linear in each body's 10 inertial parameters pi (pinocchio's
joint-torque regressor, Y(q, qd, qdd) pi; Atkeson, An & Hollerbach 1986):

    delta_tau = Y_k (pi_k(theta) - pi_k,0)

for link k, pi_k,0 its nominal (URDF or parameter-file) inertial. On a given motion only some
combinations of pi_k act on the torques (base parameters; e.g. nothing of the first link but its
inertia about the first axis). The fit is therefore

* **physical by construction**: pi_k(theta) in the log-Cholesky parametrisation of the pseudo-inertia
  (Rucker & Wensing 2022, :mod:`cobot_observer_core.inertials`): mass > 0, inertia positive definite,
  triangle inequalities, for every theta;
* **regularised toward the nominal link** where the data say nothing: a Gaussian prior on the change,
  sigma = :data:`PRIOR` x (m0, m0 L, m0 L^2) for mass, first moment and inertia (m0 the nominal mass,
  L the link's size), added to the noise-weighted least squares (a MAP estimate, cf. Gaz et al. 2019's
  penalties toward CAD values), so unidentifiable combinations stay at the URDF's values;
* **inside a sane box around the link**: the bounding box of the link's own origin, its child joints'
  origins and its nominal COM, grown by :data:`BOX_MARGIN` x L + 2 cm on each side (a stiff penalty
  beyond it: a COM outside the link's extent is not what a CAD error looks like).

Rule (e) of the selection tests the *base parameters* of the change: the identifiable directions of the
link's regressor on the fit rows (SVD of the scaled, weighted regressor), with their HAC standard errors.
"""
from __future__ import annotations

import numpy as np
from cobot_observer_core import inertials as li
from scipy.optimize import least_squares

from .library import Candidate, Context

#: prior standard deviation of a link's inertial change, as a fraction of its physical scale
PRIOR = 0.5
#: the COM box's margin around the link's extent, as a fraction of the link's size L (plus 2 cm)
BOX_MARGIN = 0.1
#: singular values below this fraction of the largest are not identifiable (scaled regressor)
IDENTIFIABLE = 1e-3


def body_Y(ctx: Context) -> np.ndarray:
    """Parallel-filtered body regressor rows (N, n, n, 10) as measured: [row, joint torque, body, param]."""
    if getattr(ctx, "_body_Y", None) is None:
        dyn, n = ctx.model.dynamics, ctx.n
        full = {id(s): np.array([dyn.body_regressor(q, qd, qdd) for q, qd, qdd in zip(s.q, s.qd, s.qdd)])
                for s in ctx.ds.segments}
        ctx._body_Y = np.stack([ctx.phys(lambda s, k=k: full[id(s)][:, k].reshape(len(s.q), -1), k)
                                for k in range(n)], axis=1).reshape(ctx.ds.N, n, n, 10)
    return ctx._body_Y



def best_of_starts(resid, jac, starts, lo, hi, max_nfev: int, fallback: np.ndarray) -> np.ndarray:
    """The bounded least-squares optimum (trust-region reflective) of the best of several starts, each
    moved just inside the box; ``fallback`` if none improves on an infinite cost."""
    best, cost = fallback, np.inf
    for x0 in starts:
        x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
        res = least_squares(resid, x0, jac=jac, bounds=(lo, hi), method="trf", max_nfev=max_nfev, x_scale="jac")
        if res.cost < cost:
            best, cost = res.x, res.cost
    return best

class LinkInertial(Candidate):
    """link_inertial on joint j: the inertial of j's child link (10 log-Cholesky parameters)."""

    def __post_init__(self):
        ctx, j = self.ctx, self.joint
        self.nl_names = [f"theta{i}" for i in range(10)]
        self.nl_bounds = [(-60.0, 60.0)] * 10
        urdf = li.urdf_link_inertial(ctx.model.urdf_path, ctx.names[j])
        self.link = urdf.link
        given = ctx.model.link_inertials.get(j)
        if given is None:
            self.m0, self.c0, self.I0 = urdf.mass, urdf.com, urdf.inertia
        else:
            self.m0, self.c0 = float(given[0]), np.asarray(given[1], float)
            self.I0 = urdf.inertia if given[2] is None else li.inertia_matrix(given[2])
        pm = ctx.model.dynamics.model
        self.own = np.array([i - 1 for i in pm.supports[j + 1] if i > 0])    # joints this body loads
        child = [np.asarray(pm.jointPlacements[c].translation) for c in range(1, pm.njoints)
                 if pm.parents[c] == j + 1]
        self.L = max([np.linalg.norm(self.c0), 0.05] + [np.linalg.norm(p) for p in child])
        pts = np.array([np.zeros(3), self.c0] + child)
        margin = BOX_MARGIN * self.L + 0.02
        self.box = (pts.min(axis=0) - margin, pts.max(axis=0) + margin)
        ms = max(self.m0, 0.1)
        self.scale = PRIOR * np.array([ms, *[ms * self.L] * 3, *[ms * self.L ** 2] * 6])
        self.valid = self.m0 > 0 and li.physical_problem(self.m0, self.c0, self.I0) is None
        self.pi0 = li.dynamic_params(self.m0, self.c0, self.I0) if self.valid else np.zeros(10)
        self.theta0 = li.theta_of(self.m0, self.c0, self.I0) if self.valid else np.zeros(10)

    # -- what the selection sees -------------------------------------------------------------
    @property
    def joints(self) -> np.ndarray:
        return self.own

    fits_all_joints = True          # Selector.joints_for: it changes several joints' torques at once

    def label(self) -> str:
        return f"{self.link} ({self.joint_name})"

    def Y(self) -> np.ndarray:
        return body_Y(self.ctx)[:, :, self.joint, :]

    def pi(self, theta) -> np.ndarray:
        return li.dynamic_params(*li.inertial_of_theta(np.asarray(theta, float)))

    def design(self, nl):
        b = self.keyed(tuple(np.round(nl, 12)), lambda: self.Y() @ (self.pi(nl) - self.pi0))
        return b, np.zeros((self.ctx.ds.N, self.ctx.n, 0))

    def nl_jacobian(self, nl) -> np.ndarray:
        """d(torque change)/d(theta), (N, n, 10): the link's regressor times the log-Cholesky Jacobian."""
        return self.Y() @ li.pi_and_jacobian(np.asarray(nl, float))[1]

    def nl_prior_precision(self, nl) -> np.ndarray:
        """The prior's precision in theta: D^T diag(1/scale^2) D, D = d(pi)/d(theta) (the MAP's curvature)."""
        D = li.pi_and_jacobian(np.asarray(nl, float))[1]
        return D.T @ (D / self.scale[:, None] ** 2)

    def existing(self):
        return {"mass": self.m0, "com": self.c0.tolist(), "inertia": li.inertia_six(self.I0)}

    def parameters(self, lin, nl):
        m, c, I = li.inertial_of_theta(np.asarray(nl, float))
        return {"mass": m, "com": c.tolist(), "inertia": li.inertia_six(I)}

    def physical(self, p):
        return li.physical_problem(p["mass"], p["com"], li.inertia_matrix(p["inertia"])) is None

    def derived(self, p: dict, cov=None) -> dict:
        dc = (np.asarray(p["com"]) - self.c0).tolist()
        out = {"link": self.link, "nominal_mass": self.m0, "change_com": dc,
               "change_mass_percent": 100.0 * (p["mass"] - self.m0) / self.m0}
        if cov is not None:
            out["resolved"] = resolved_change(self, p, *cov)
        return out

    def variable(self):
        G = self.ctx.G[:, self.own]
        k = int(self.own[np.argmax(np.std(G, axis=0))])
        return f"nominal gravity torque G[{self.ctx.names[k]}] [N·m]", self.ctx.G[:, k]

    # -- the fit -----------------------------------------------------------------------------
    def refine(self, r: np.ndarray, w: np.ndarray, rows, J, project=None) -> np.ndarray:
        """MAP estimate of theta for the residual r (fit rows, joints J) with weights w (J,).

        ``project``: P_perp of the linear terms fitted with it (selection._projector), applied to
        the weighted stacked rows, so that those terms are refitted with every theta."""
        Y = (self.Y()[rows][:, J, :] * w[None, :, None]).reshape(-1, 10)
        y = (r * w[None, :]).reshape(-1)
        if project is not None:
            Y, y = project(Y), project(y)
        A = Y.T @ Y
        b = Y.T @ y
        A += np.diag(1.0 / self.scale ** 2)                 # the prior toward the nominal link
        R = np.linalg.cholesky(A).T                         # A = R^T R
        z = np.linalg.solve(R.T, b)                         # cost = |R d - z|^2 + const
        lo_c, hi_c = self.box
        box = self.L

        kbox = 10.0 * np.sqrt(np.trace(A) / 10) / box

        def resid(theta):
            c = theta[7:10]
            out = np.maximum(lo_c - c, c - hi_c)
            return np.concatenate([R @ (li.pi_and_jacobian(theta)[0] - self.pi0) - z, kbox * np.maximum(out, 0)])

        def jac(theta):
            Jb = np.zeros((3, 10))
            c = theta[7:10]
            out = np.maximum(lo_c - c, c - hi_c)
            Jb[:, 7:10] = np.diag(kbox * (out > 0) * np.where(c > hi_c, 1.0, -1.0))
            return np.vstack([R @ li.pi_and_jacobian(theta)[1], Jb])
        starts = [self._cache["last"]] if "last" in self._cache else [self.theta0]   # warm start
        d_lin = np.linalg.solve(A, b)                       # the unconstrained MAP change
        m, c, I = li.from_dynamic_params(self.pi0 + d_lin) if self.pi0[0] + d_lin[0] > 0 else (0, 0, 0)
        if m > 0 and li.physical_problem(m, c, I) is None:
            theta = li.theta_of(m, c, I)
            if np.all((c >= lo_c) & (c <= hi_c)):          # physical and in the box: it is the optimum
                self._cache["last"] = theta
                return theta
            starts.append(theta)
        t0, L = self.theta0, self.L                          # a box no sane link leaves (log scale for
        lo = np.concatenate([t0[:4] - [2.3, 5, 5, 5], [-2 * L] * 3, self.c0 - 2 * L])   # mass, V's diagonal)
        hi = np.concatenate([t0[:4] + [2.3, 5, 5, 5], [2 * L] * 3, self.c0 + 2 * L])
        best = best_of_starts(resid, jac, starts, lo, hi, 60, self.theta0)
        self._cache["last"] = best
        return best

    def magnitudes(self, p: dict, unc: dict) -> list[tuple[str, float, float]]:
        """Rule (e): the best-resolved base parameter of the change (identifiable direction, std)."""
        cov = unc.get("_cov")
        if cov is None:
            return [("base parameter", 0.0, float("nan"))]
        keys, C, v0 = cov
        rows = self.ctx.ds.fit_rows
        Y = (self.Y()[rows][:, self.own, :] * self.scale).reshape(-1, 10)
        _, s, Vt = np.linalg.svd(Y, full_matrices=False)
        U = Vt[s > IDENTIFIABLE * s[0]]                     # identifiable directions (scaled space)
        d = (li.dynamic_params(*self._unpack(v0)) - self.pi0) / self.scale
        G = np.zeros((10, len(v0)))                          # d(pi)/d(parameter entry)
        for i in range(len(v0)):
            h = 1e-7 * max(abs(v0[i]), 1e-3)
            x = v0.copy()
            x[i] += h
            G[:, i] = (li.dynamic_params(*self._unpack(x)) - li.dynamic_params(*self._unpack(v0))) / h
        G /= self.scale[:, None]
        out = []
        for k, u in enumerate(U):
            g = u @ G
            out.append((f"base parameter {k + 1} of {self.link}", float(abs(u @ d)),
                        float(np.sqrt(max(g @ C @ g, 0.0)))))
        out = [m for m in out if m[2] > 0]                  # a zero std: a direction the fit did not move
        return [max(out, key=lambda m: m[1] / m[2])] if out else [("base parameter", 0.0, float("nan"))]

    @staticmethod
    def _unpack(v: np.ndarray):
        return float(v[0]), v[1:4], li.inertia_matrix(v[4:10])


def resolved_change(link: LinkInertial, p: dict, keys: list[str], C: np.ndarray, v0: np.ndarray,
                    prefix: str = "") -> dict:
    """What the data resolve of a link's inertial change, with 95 % HAC intervals (delta method).

    The torques see a link through its base parameters; its mass and its COM are often not separately
    identified (a mass change at the link's origin moves no joint it loads), while its first moment
    m c, what gravity acts on, usually is. A quantity is *resolved* when its 95 % interval excludes no
    change (|change| > 1.96 std). ``keys``, ``C``, ``v0``: the flat parameter covariance of the fit
    (:func:`.uncertainty.uncertainty`); ``prefix`` selects the link's entries in a whole-arm fit."""
    idx = {k: i for i, k in enumerate(keys)}
    im = idx[prefix + "mass"]
    ic = [idx[f"{prefix}com[{i}]"] for i in range(3)]
    m, c = float(v0[im]), v0[ic]
    dm = m - link.m0
    sm = float(np.sqrt(max(C[im, im], 0.0)))
    # first moment h = m c: dh/dm = c, dh/dc = m I
    G = np.zeros((3, len(v0)))
    G[:, im] = c
    G[np.arange(3), ic] = m
    dh = m * c - link.m0 * link.c0
    sh = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", G, C, G), 0.0))
    sc = np.sqrt(np.maximum(C[ic, ic], 0.0))
    # a change below a thousandth of the link's own scale is no change (a zero std there is not "resolved")
    ms = 1e-3 * max(link.m0, 0.1)
    dc = c - link.c0
    return {"link": link.link,
            "mass": {"change": dm, "std": sm, "resolved": bool(abs(dm) > max(1.96 * sm, ms))},
            "first_moment": {"change": dh.tolist(), "std": sh.tolist(),
                             "resolved": bool(np.any(np.abs(dh) > np.maximum(1.96 * sh, ms * link.L)))},
            "com": {"change": dc.tolist(), "std": sc.tolist(),
                    "resolved": bool(np.any(np.abs(dc) > np.maximum(1.96 * sc, 1e-3 * link.L)))}}

