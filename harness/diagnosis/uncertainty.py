"""Parameter uncertainty of a fit (HAC sandwich, delta method) and rule (e): is a magnitude resolved?"""
from __future__ import annotations

import math

import numpy as np
from cobot_observer_core import effects as fx

from .fitting import Fit
from .library import Candidate
from .stats import Hac, sandwich

#: z of the two-sided 95 % interval used by rule (e) (the fixed-b one of the fit, ``_crit``, is larger)
Z95 = 1.96


def crit_of(unc: dict) -> float:
    """The critical value of a fit's 95 % intervals (its fixed-b one, else 1.96)."""
    return float(unc.get("_crit", Z95))


def magnitudes(cand: Candidate, p: dict, unc: dict) -> list[tuple[str, float, float]]:
    """Rule (e)'s tested quantities of a fitted candidate: (name, size, std).

    size is measured from the candidate's null (what the model has without it): for a
    linear effect the fitted change (the parameters at zero change are its null), for a
    ripple the largest harmonic amplitude of the change, for a payload its mass, for a
    delay the delay. Shape parameters (Stribeck velocity, centre of mass) are not tested.
    """
    spec = fx.EFFECTS[cand.effect]
    if hasattr(cand, "magnitudes"):             # the candidate knows its own null (link_inertial)
        return cand.magnitudes(p, unc)
    if cand.lin_names:
        lin0 = np.zeros(len(cand.lin_names))
        nl_now = _nl_of(cand, p)
        p0 = cand.parameters(lin0, nl_now)
        p1 = cand.parameters(lin0 + 1.0, nl_now)
        keys = [k for k in p0 if not isinstance(p0[k], list) and p1[k] != p0[k]]
        change = {k: float(p[k]) - float(p0[k]) for k in keys}
    else:
        keys = [k for k, v in p.items() if not isinstance(v, list)][:1]
        change = {k: float(p[k]) for k in keys}
    cov = unc.get("_cov")
    amps = spec.diagnosis.amplitudes if spec.diagnosis is not None else ()
    if amps and cov is not None:
        ck, C, _ = cov
        idx = {k: i for i, k in enumerate(ck)}
        out = []
        for name, (a, b) in amps:
            if a in change and b in change and a in idx and b in idx:
                x, y = change[a], change[b]
                A = math.hypot(x, y)
                g = np.zeros(len(ck))
                if A > 0:
                    g[idx[a]], g[idx[b]] = x / A, y / A
                out.append((name, A, float(math.sqrt(max(0.0, g @ C @ g)))))
        return [max(out, key=lambda m: m[1] - crit_of(unc) * m[2])] if out else []
    return [(k, change[k], float(unc.get(k, float("nan")))) for k in keys]


def _nl_of(cand: Candidate, p: dict) -> np.ndarray:
    """The nonlinear parameters of a candidate as fitted (those named in its parameter entry)."""
    vals = []
    for name in cand.nl_names:
        if name in p and not isinstance(p[name], list):
            vals.append(float(p[name]))
    return np.array(vals) if len(vals) == len(cand.nl_names) else np.zeros(len(cand.nl_names))


def magnitude_problem(cand: Candidate, p: dict, unc: dict) -> str | None:
    """None when every tested magnitude's 95 % interval excludes zero (rule (e)), else the reason."""
    z = crit_of(unc)
    for name, size, std in magnitudes(cand, p, unc):
        if not math.isfinite(std):
            return f"{name}: no confidence interval (its standard error is not finite)"
        if abs(size) <= z * std:
            return (f"{name}: the 95% interval {size - z * std:.3g} .. {size + z * std:.3g} "
                    f"includes zero (the fitted size is not resolved by the data)")
    return None


def _flat(p: dict) -> tuple[list[str], np.ndarray]:
    keys, vals = [], []
    for k, v in p.items():
        if isinstance(v, list):
            for i, x in enumerate(v):
                keys.append(f"{k}[{i}]")
                vals.append(x)
        else:
            keys.append(k)
            vals.append(v)
    return keys, np.array(vals, dtype=float)


def _term_pred(cand: Candidate, nl: np.ndarray, theta: np.ndarray) -> np.ndarray:
    b, C = cand.design(nl)
    return (0.0 if b is None else b) + (C @ theta if C.shape[2] else 0.0)


def uncertainty(fit: Fit, e, w, rows, hac: Hac) -> list[dict]:
    """Per term: {parameter: std} from the HAC sandwich over all parameters (delta method).

    The std is that of :func:`.stats.sandwich` (kernel HAC, at least what the noise process gives);
    ``_crit`` is the critical value of the 95 % interval (fixed-b, >= 1.96): estimate +- _crit x std.
    """
    N, n = e.shape
    cols, index = [], []
    for k, t in enumerate(fit.terms):
        _, C = t.cand.design(t.nl)
        for i in range(C.shape[2]):
            cols.append(C[:, :, i])
            index.append((k, "lin", i))
        if hasattr(t.cand, "nl_jacobian"):        # analytic d(torque)/d(nonlinear parameters): inertials
            Jnl = t.cand.nl_jacobian(t.nl)
            for i in range(Jnl.shape[2]):
                cols.append(Jnl[:, :, i])
                index.append((k, "nl", i))
            continue
        for i in range(len(t.nl)):
            h = 1e-4 * max(abs(t.nl[i]), 1e-2)
            hi, lo = t.nl.copy(), t.nl.copy()
            hi[i] += h
            lo[i] = max(lo[i] - h, t.cand.nl_bounds[i][0]) if t.cand.nl_bounds else lo[i] - h
            if hi[i] == lo[i]:
                cols.append(np.zeros((N, n)))
            else:
                cols.append((_term_pred(t.cand, hi, fit.theta[k]) - _term_pred(t.cand, lo, fit.theta[k]))
                            / (hi[i] - lo[i]))
            index.append((k, "nl", i))
    out: list[dict] = [{} for _ in fit.terms]
    if not cols:
        return out
    Jm = np.stack(cols, axis=2)[rows]
    r = (e - fit.pred)[rows]
    prior = np.zeros((len(cols), len(cols)))     # MAP terms (inertials): their prior's precision
    for k, t in enumerate(fit.terms):
        if hasattr(t.cand, "nl_prior_precision"):
            idx = [m for m, (kk, kind, _) in enumerate(index) if kk == k and kind == "nl"]
            prior[np.ix_(idx, idx)] += t.cand.nl_prior_precision(t.nl)
    cov, crit = sandwich(Jm, r, w, hac.on(rows, np.arange(n)), prior if np.any(prior) else None)
    for k, t in enumerate(fit.terms):
        idx = [m for m, (kk, _, _) in enumerate(index) if kk == k]
        lin_idx = [m for m in idx if index[m][1] == "lin"]
        nl_idx = [m for m in idx if index[m][1] == "nl"]
        x0 = np.concatenate([fit.theta[k], t.nl])
        keys, v0 = _flat(t.cand.parameters(fit.theta[k], t.nl))
        D = np.zeros((len(v0), len(x0)))
        for i in range(len(x0)):
            h = 1e-6 * max(abs(x0[i]), 1e-3)
            x = x0.copy()
            x[i] += h
            lin, nl = x[:len(fit.theta[k])], x[len(fit.theta[k]):]
            D[:, i] = (_flat(t.cand.parameters(lin, nl))[1] - v0) / h
        sub = cov[np.ix_(lin_idx + nl_idx, lin_idx + nl_idx)]
        var = np.einsum("ij,jk,ik->i", D, sub, D)
        out[k] = {key: float(math.sqrt(max(v, 0.0))) for key, v in zip(keys, var)}
        out[k]["_cov"] = (keys, D @ sub @ D.T, v0)
        out[k]["_crit"] = crit
    return out
