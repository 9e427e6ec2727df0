"""Whole-arm rigid-body identification: every link's 10 inertial parameters at once, physically.

The joint torques are linear in the inertial parameters of all bodies (Atkeson, An & Hollerbach
1986), tau = Y(q, qd, qdd) pi, pi = (pi_1, ..., pi_n). On a given motion only the *base parameters*
act (Gautier & Khalil 1990: the identifiable combinations, here the right singular vectors of the
weighted regressor with non-negligible singular values); the others are fixed by the prior.
The estimate is the one of the UR10e's authors (Mamedov & Mikhel 2020) and of Gaz et al. 2019,
built from the user's own recordings:

* **physical for every link**: each pi_k in the log-Cholesky parametrisation of its pseudo-inertia
  (Rucker & Wensing 2022): mass > 0, inertia positive definite, triangle inequalities;
* **regularised toward the URDF** where the data say nothing: the prior of :mod:`.inertial`
  (sigma = PRIOR x the link's mass, first-moment and inertia scales), i.e. a MAP estimate;
* **COM inside a box around each link** (:mod:`.inertial`'s box).

It is one candidate of the diagnosis (``link_inertial:arm``), competing with the single links
(parsimony prefers one link when one link explains it: a single link is a special case of the
whole arm), and the rigid-body part of ``identify --rigid-body``. A finding writes one
``link_inertial`` entry per link whose inertial moved.
"""
from __future__ import annotations

import numpy as np
from cobot_observer_core import inertials as li

from .inertial import IDENTIFIABLE, LinkInertial, best_of_starts, body_Y, resolved_change
from .library import Candidate

#: a link whose fitted inertial differs from its nominal one by less than this (relative, in the
#: prior's scaled units) is not written to the parameter file
UNCHANGED = 1e-6


class ArmInertials(Candidate):
    """link_inertial on every link at once (``joint`` None): 10 log-Cholesky parameters per link."""

    # sixty parameters reproduce much of a torque offset, a rotor inertia or a payload on this data: the
    # simple physics is tried first, the whole arm takes what is left
    last_resort = True

    def __post_init__(self):
        ctx = self.ctx
        links = [LinkInertial(self.effect, j, ctx) for j in range(ctx.n)]
        self.links = [k for k in links if k.valid]
        self.idx = np.array([k.joint for k in self.links], dtype=int)
        self.nl_names = [f"theta{k.joint}_{i}" for k in self.links for i in range(10)]
        self.nl_bounds = [(-60.0, 60.0)] * len(self.nl_names)
        self.pi0 = np.concatenate([k.pi0 for k in self.links])
        self.theta0 = np.concatenate([k.theta0 for k in self.links])
        self.scale = np.concatenate([k.scale for k in self.links])

    @classmethod
    def applies(cls, ctx) -> bool:
        return ctx.n >= 2

    fits_all_joints = True

    @property
    def valid(self) -> bool:
        return len(self.links) >= 2

    def label(self) -> str:
        return "the rigid-body parameters of every link"

    def Y(self) -> np.ndarray:
        """(N, n, 10 L): every valid link's regressor columns side by side (computed once)."""
        if getattr(self, "_Y", None) is None:
            Yb = body_Y(self.ctx)[:, :, self.idx, :]
            self._Y = Yb.reshape(Yb.shape[0], Yb.shape[1], -1)
        return self._Y

    def pi(self, theta) -> np.ndarray:
        t = np.asarray(theta, float).reshape(-1, 10)
        return np.concatenate([li.dynamic_params(*li.inertial_of_theta(x)) for x in t])

    def design(self, nl):
        key = tuple(np.round(nl, 12))
        b = self.keyed(key, lambda: self.Y() @ (self.pi(nl) - self.pi0))
        return b, np.zeros((self.ctx.ds.N, self.ctx.n, 0))

    def nl_jacobian(self, nl) -> np.ndarray:
        """d(torque change)/d(theta), (N, n, 10 L): the regressor times the log-Cholesky Jacobian."""
        return self.Y() @ self._pi_jac(np.asarray(nl, float))[1]

    def nl_prior_precision(self, nl) -> np.ndarray:
        """The prior's precision in theta: D^T diag(1/scale^2) D, D = d(pi)/d(theta) (the MAP's curvature)."""
        D = self._pi_jac(np.asarray(nl, float))[1]
        return D.T @ (D / self.scale[:, None] ** 2)

    # -- parameters: flat keys "<joint>.mass", "<joint>.com", "<joint>.inertia" -------------------------
    def _split(self, nl) -> list[tuple[LinkInertial, tuple]]:
        t = np.asarray(nl, float).reshape(-1, 10)
        return [(k, li.inertial_of_theta(x)) for k, x in zip(self.links, t)]

    def parameters(self, lin, nl):
        out = {}
        for k, (m, c, I) in self._split(nl):
            out[f"{k.joint_name}.mass"] = m
            out[f"{k.joint_name}.com"] = c.tolist()
            out[f"{k.joint_name}.inertia"] = li.inertia_six(I)
        return out

    def existing(self):
        out = {}
        for k in self.links:
            for key, v in k.existing().items():
                out[f"{k.joint_name}.{key}"] = v
        return out

    def entries(self, p: dict) -> list[tuple[str, dict]]:
        """(joint name, link_inertial parameters) of every link whose inertial moved: what is written."""
        out = []
        for k in self.links:
            j = k.joint_name
            m, c, I6 = p[f"{j}.mass"], p[f"{j}.com"], p[f"{j}.inertia"]
            d = (li.dynamic_params(m, c, li.inertia_matrix(I6)) - k.pi0) / k.scale
            if np.max(np.abs(d)) > UNCHANGED:
                out.append((j, {"mass": m, "com": list(c), "inertia": list(I6)}))
        return out

    def physical(self, p):
        return all(li.physical_problem(p[f"{k.joint_name}.mass"], p[f"{k.joint_name}.com"],
                                       li.inertia_matrix(p[f"{k.joint_name}.inertia"])) is None for k in self.links)

    def derived(self, p: dict, cov=None) -> dict:
        per = {}
        for k in self.links:
            j = k.joint_name
            d = k.derived({"mass": p[f"{j}.mass"], "com": p[f"{j}.com"]})
            per[j] = {"link": d["link"], "nominal_mass": d["nominal_mass"],
                      "change_mass": p[f"{j}.mass"] - k.m0, "change_com": d["change_com"]}
            if cov is not None:
                per[j]["resolved"] = resolved_change(k, p, *cov, prefix=f"{j}.")
        out = {"links": per}
        if cov is not None:
            base = self.base_change(p, cov)
            out["base_parameters"] = {"count": len(base), "of": len(self.pi0),
                                      "resolved": [b for b in base if b["resolved"]]}
        return out

    def variable(self):
        G = self.ctx.G
        k = int(np.argmax(np.std(G, axis=0)))
        return f"nominal gravity torque G[{self.ctx.names[k]}] [N·m]", G[:, k]

    # -- the fit -------------------------------------------------------------------------------------
    def refine(self, r: np.ndarray, w: np.ndarray, rows, J, project=None) -> np.ndarray:
        """MAP estimate of every link's theta for the residual r (fit rows, joints J), weights w (J,)."""
        P = len(self.pi0)
        Y = (self.Y()[rows][:, J, :] * w[None, :, None]).reshape(-1, P)
        y = (r * w[None, :]).reshape(-1)
        if project is not None:
            Y, y = project(Y), project(y)
        A = Y.T @ Y + np.diag(1.0 / self.scale ** 2)        # the prior toward the nominal links
        b = Y.T @ y
        d_lin = np.linalg.solve(A, b)                        # the unconstrained MAP change
        theta, inside = self._theta_of_pi(self.pi0 + d_lin)
        if inside:
            self._cache["last"] = theta
            return theta
        R = np.linalg.cholesky(A).T
        z = np.linalg.solve(R.T, b)
        lo_c = np.concatenate([k.box[0] for k in self.links])
        hi_c = np.concatenate([k.box[1] for k in self.links])
        L = np.array([k.L for k in self.links])
        kbox = 10.0 * np.sqrt(np.trace(A) / P) / np.repeat(L, 3)
        cidx = np.concatenate([10 * i + np.arange(7, 10) for i in range(len(self.links))])

        def resid(theta):
            c = theta[cidx]
            out = np.maximum(np.maximum(lo_c - c, c - hi_c), 0.0)
            return np.concatenate([R @ (self._pi_jac(theta)[0] - self.pi0) - z, kbox * out])

        def jac(theta):
            c = theta[cidx]
            out = np.maximum(lo_c - c, c - hi_c)
            Jb = np.zeros((len(cidx), P))
            Jb[np.arange(len(cidx)), cidx] = kbox * (out > 0) * np.where(c > hi_c, 1.0, -1.0)
            return np.vstack([R @ self._pi_jac(theta)[1], Jb])
        lo = np.concatenate([k.theta0 - np.r_[2.3, 5, 5, 5, [2 * k.L] * 3, [2 * k.L] * 3] for k in self.links])
        hi = np.concatenate([k.theta0 + np.r_[2.3, 5, 5, 5, [2 * k.L] * 3, [2 * k.L] * 3] for k in self.links])
        starts = [self._cache.get("last", self.theta0), theta]
        best = best_of_starts(resid, jac, starts, lo, hi, 80, self.theta0)
        self._cache["last"] = best
        return best

    def _theta_of_pi(self, pi: np.ndarray) -> tuple[np.ndarray, bool]:
        """log-Cholesky theta of the links' parameters, and whether every link is physical and in its box
        (else theta is the nominal one where a link is not physical)."""
        out, inside = [], True
        for k, x in zip(self.links, pi.reshape(-1, 10)):
            ok = x[0] > 0
            if ok:
                m, c, I = li.from_dynamic_params(x)
                ok = li.physical_problem(m, c, I) is None
            if ok:
                out.append(li.theta_of(m, c, I))
                inside &= bool(np.all((c >= k.box[0]) & (c <= k.box[1])))
            else:
                out.append(k.theta0)
                inside = False
        return np.concatenate(out), inside

    def _pi_jac(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every link's pi and the block-diagonal d(pi)/d(theta)."""
        t = theta.reshape(-1, 10)
        p, d = li.pi_and_jacobian_batch(t)
        L = len(t)
        D = np.zeros((L, 10, L, 10))
        D[np.arange(L), :, np.arange(L), :] = d
        return p.reshape(-1), D.reshape(10 * L, 10 * L)

    PARAM_NAMES = ("m", "m·cx", "m·cy", "m·cz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
    PARAM_UNITS = ("kg",) + ("kg·m",) * 3 + ("kg·m²",) * 6

    def base_parameters(self, rtol: float = IDENTIFIABLE) -> dict:
        """Base parameters of the whole arm on the fit rows (Gautier & Khalil 1990, by QR with column pivoting).

        On the scaled, weighted regressor W (rows, 10 L), QR with pivoting picks r independent columns I; every
        other column is a combination of them, W_D = W_I beta. The base parameters are then, in physical units,
        b_i = pi_I(i) + sum_j beta_ij (s_I(i) / s_D(j)) pi_D(j): one standard parameter plus what it absorbs.
        Returns the index sets, the coefficient matrix (r, P) mapping pi to b, names and units."""
        from scipy.linalg import qr
        rows = self.ctx.ds.fit_rows
        W = (self.Y()[rows] * self.scale).reshape(-1, len(self.pi0))
        _, R, perm = qr(W, mode="economic", pivoting=True)
        d = np.abs(np.diag(R))
        r = int(np.sum(d > rtol * d[0])) if len(d) and d[0] > 0 else 0
        I, D = perm[:r], perm[r:]
        beta = np.linalg.solve(R[:r, :r], R[:r, r:]) if r and len(D) else np.zeros((r, len(D)))
        A = np.zeros((r, len(self.pi0)))
        A[np.arange(r), I] = 1.0
        if len(D):
            A[:, D] = beta * (self.scale[I][:, None] / self.scale[D][None, :])
        label = lambda i: f"{self.PARAM_NAMES[i % 10]}[{self.links[i // 10].link}]"
        return {"A": A, "independent": I, "names": [label(i) for i in range(len(self.pi0))],
                "units": [self.PARAM_UNITS[i % 10] for i in I]}

    def _pi_jacobian(self, keys, v0: np.ndarray) -> np.ndarray:
        """d(every link's 10 parameters)/d(the finding's flat parameters), forward differences."""
        base = self._pi_of_flat(keys, v0)
        G = np.zeros((len(self.pi0), len(v0)))
        for i in range(len(v0)):
            h = 1e-7 * max(abs(v0[i]), 1e-3)
            x = v0.copy()
            x[i] += h
            G[:, i] = (self._pi_of_flat(keys, x) - base) / h
        return G

    def base_change(self, p: dict, cov) -> list[dict]:
        """Each base parameter's change from the URDF with its HAC std (delta method), largest |z| first."""
        bp = self.base_parameters()
        A = bp["A"]
        keys, C, v0 = cov
        G = self._pi_jacobian(keys, v0)
        AG = A @ G
        db = A @ (self._pi_of_flat(keys, v0) - self.pi0)
        sd = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", AG, C, AG), 0.0))
        out = []
        for i in range(len(db)):
            terms = sorted(((A[i, k], bp["names"][k]) for k in np.flatnonzero(np.abs(A[i]) > 1e-9)),
                           key=lambda x: -abs(x[0]) if x[1] != bp["names"][bp["independent"][i]] else -np.inf)
            expr = " + ".join((f"{c:.3g} " if abs(c - 1.0) > 1e-9 else "") + nm for c, nm in terms[:4])
            if len(terms) > 4:
                expr += f" + {len(terms) - 4} more"
            small = 1e-3 * np.abs(A[i]) @ np.abs(self.pi0) + 1e-9
            out.append({"expression": expr, "unit": bp["units"][i], "change": float(db[i]), "std": float(sd[i]),
                        "resolved": bool(abs(db[i]) > max(1.96 * sd[i], small))})
        return sorted(out, key=lambda x: -abs(x["change"]) / max(x["std"], 1e-300))

    def base_directions(self) -> tuple[np.ndarray, np.ndarray]:
        """Identifiable directions (rows, in the prior's scaled units) of the whole-arm regressor on the fit
        rows, and their singular values (Gautier & Khalil's base parameters, by SVD)."""
        rows = self.ctx.ds.fit_rows
        Y = (self.Y()[rows] * self.scale).reshape(-1, len(self.pi0))
        _, s, Vt = np.linalg.svd(Y, full_matrices=False)
        keep = s > IDENTIFIABLE * s[0]
        return Vt[keep], s[keep]

    def magnitudes(self, p: dict, unc: dict) -> list[tuple[str, float, float]]:
        """Rule (e): the best-resolved base parameter of the change (identifiable direction, std)."""
        cov = unc.get("_cov")
        if cov is None:
            return [("base parameter", 0.0, float("nan"))]
        keys, C, v0 = cov
        U, _ = self.base_directions()
        d = (self._pi_of_flat(keys, v0) - self.pi0) / self.scale
        G = self._pi_jacobian(keys, v0) / self.scale[:, None]
        out = []
        for k, u in enumerate(U):
            g = u @ G
            out.append((f"base parameter {k + 1} of the arm", float(abs(u @ d)), float(np.sqrt(max(g @ C @ g, 0.0)))))
        out = [m for m in out if m[2] > 0]
        return [max(out, key=lambda m: m[1] / m[2])] if out else [("base parameter", 0.0, float("nan"))]

    def _pi_of_flat(self, keys: list[str], v: np.ndarray) -> np.ndarray:
        """The links' pinocchio parameters from a flat parameter vector (uncertainty's key order)."""
        val = dict(zip(keys, v))
        out = []
        for k in self.links:
            j = k.joint_name
            m = val[f"{j}.mass"]
            c = np.array([val[f"{j}.com[{i}]"] for i in range(3)])
            I6 = [val[f"{j}.inertia[{i}]"] for i in range(6)]
            out.append(li.dynamic_params(m, c, li.inertia_matrix(I6)))
        return np.concatenate(out)
