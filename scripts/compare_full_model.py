"""Held-out RMSE of a published *full* identified model next to a diagnosis (for checking only).

The published rigid-body parameters are read at run time from a table (one row per link: link, Ixx Ixy
Ixz Iyy Iyz Izz about the link ORIGIN [kg m^2], m*cx m*cy m*cz [kg m], m [kg], in the link's URDF
frame; '#' comments), e.g. ../shared/data/ur10e/authors_rigid_body_parameters.txt. They may be
base-parameter values (not individually physical), so they cannot go into a parameter file; their
torque is evaluated through the joint-torque regressor instead:

    tau_full = tau_model(URDF + PUBLISHED params: friction, rotor inertia, offsets)
               + sum_k Y_k (pi_k,table - pi_k,URDF)

on the same filtered data set, split and excluded rows as ``cobot-observer diagnose`` used (its
diagnosis.json in OUT). Nothing of the table enters the diagnosis. Writes OUT/full_model_comparison.json
and prints a markdown table (nominal, published friction + rotor inertia, published full, diagnosed).

    python scripts/compare_full_model.py --urdf U --table T --published P.json --out DIR FIT.csv \
        [--validate V.csv ...]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from cobot_observer.diagnosis.inertial import body_Y
from cobot_observer.diagnosis.library import Context
from cobot_observer.diagnosis.signals import Options, make_dataset
from cobot_observer.recording import read_recording
from cobot_observer_core import inertials as li
from cobot_observer_core import load_model


def read_table(path: Path) -> dict[str, np.ndarray]:
    """{link: pinocchio's 10 parameters (m, m c, I_o xx xy yy xz yz zz)} of a published table."""
    out = {}
    for line in Path(path).read_text().splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        f = line.split()
        ixx, ixy, ixz, iyy, iyz, izz, hx, hy, hz, m = map(float, f[1:11])
        out[f[0]] = np.array([m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz])
    return out


def dataset(urdf, fit, validate, diag: dict):
    n = load_model(urdf).n
    opt = Options(**{k: v for k, v in diag["options"].items() if k in Options.__dataclass_fields__})
    ds = make_dataset([read_recording(p, n) for p in fit], [read_recording(p, n) for p in validate], n, opt)
    names = [s.name for s in ds.segments]
    for ev in diag.get("collision_like_events", []):          # the rows diagnose excluded
        i = names.index(ev["recording"])
        seg = ds.seg_id == i
        ds.valid &= ~(seg & (ds.t >= ev["t_start"] - 0.25) & (ds.t <= ev["t_end"] + 0.25))
    return ds


def rmse(e, rows):
    r = e[rows]
    return np.sqrt(np.mean(r * r, axis=0))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--urdf", required=True)
    ap.add_argument("--table", required=True)
    ap.add_argument("--published", required=True)
    ap.add_argument("--out", required=True, help="the diagnose output folder (diagnosis.json, params.json)")
    ap.add_argument("fit", nargs="+")
    ap.add_argument("--validate", nargs="*", default=[])
    a = ap.parse_args(argv)
    out = Path(a.out)
    diag = json.loads((out / "diagnosis.json").read_text())
    ds = dataset(a.urdf, a.fit, a.validate, diag)
    rows = ds.test_rows
    table = read_table(Path(a.table))
    res, err = {}, {}
    for key, params in (("nominal", None), ("published", a.published), ("diagnosed", out / "params.json")):
        err[key] = Context(ds, load_model(a.urdf, params)).e
        res[key] = rmse(err[key], rows)
    pub = Context(ds, load_model(a.urdf, a.published))
    Y = body_Y(pub)                                            # (N, n, n, 10)
    names = pub.names
    delta = np.zeros((ds.N, pub.n))
    for k, joint in enumerate(names):
        urdf_link = li.urdf_link_inertial(a.urdf, joint)
        if urdf_link.link not in table:
            continue
        d = table[urdf_link.link] - li.dynamic_params(urdf_link.mass, urdf_link.com, urdf_link.inertia)
        delta += Y[:, :, k, :] @ d
    err["published_full"] = pub.e - delta
    res["published_full"] = rmse(err["published_full"], rows)
    per_rec = {}                                               # each held-out recording on its own
    for i, s in enumerate(ds.segments):
        r_i = rows & (ds.seg_id == i)
        if r_i.any():
            per_rec[s.name] = {k: dict(zip(pub.names, rmse(v, r_i).tolist())) for k, v in err.items()}
    report = {"joints": names, "rows_held_out": int(rows.sum()), "table": str(a.table), "published": str(a.published),
              "rmse": {k: dict(zip(names, v.tolist())) for k, v in res.items()},
              "diagnosed_over_published_full": dict(zip(names, (res["diagnosed"] / res["published_full"]).tolist())),
              "mean_ratio": float(np.mean(res["diagnosed"] / res["published_full"])),
              "per_recording": per_rec}
    (out / "full_model_comparison.json").write_text(json.dumps(report, indent=2) + "\n")
    print("| joint | nominal | published friction + rotor inertia | published full model | diagnosed | "
          "diagnosed / full |")
    print("|---|---|---|---|---|---|")
    for j, nm in enumerate(names):
        print(f"| {nm} | {res['nominal'][j]:.3g} | {res['published'][j]:.3g} | {res['published_full'][j]:.3g} | "
              f"{res['diagnosed'][j]:.3g} | {res['diagnosed'][j] / res['published_full'][j]:.2f} |")
    print(f"| mean ratio | | | | | {report['mean_ratio']:.2f} |")
    for rec, v in per_rec.items():
        ratio = [v["diagnosed"][j] / v["published_full"][j] for j in names]
        print(f"\n{rec}: diagnosed / published full per joint "
              + ", ".join(f"{j} {r:.2f}" for j, r in zip(names, ratio)) + f"; mean {np.mean(ratio):.2f}")


if __name__ == "__main__":
    main()
