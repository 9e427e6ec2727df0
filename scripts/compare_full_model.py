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
        [--validate V.csv ...] [--check C.csv ...]

``--check``: recordings the diagnosis never saw (neither fit nor held out), e.g. of another kind of motion;
all their rows are compared, except, where the arm holds a pose, the rows where someone pushes it
(``pushes``: a model-free rule on the measured torque, the same rows for every model).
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


#: a pose is held when every joint's 99th-percentile speed is below this [rad/s]
HOLDING = 0.02
#: [rad/s] a push moves the held arm against its controller: any joint faster than this (or 10x the
#: recording's robust speed noise, if larger) is a push
PUSH_SPEED = 1e-3
#: [s] rows this close to a push are excluded too (the hand's approach and release)
PUSH_MARGIN = 0.5


def pushes(ds) -> np.ndarray:
    """(N,) rows of held-pose segments where someone pushes the arm (and PUSH_MARGIN around them).

    Model-free, so that every model is compared on the same rows: the hand displaces the held arm, so its
    joints move; the torque that static friction holds after a push is left in (no model predicts it, and
    it is part of holding a pose)."""
    out = np.zeros(ds.N, dtype=bool)
    for i, _ in enumerate(ds.segments):
        seg = np.flatnonzero(ds.seg_id == i)
        qd = np.abs(ds.qd[seg])
        if np.percentile(qd, 99) >= HOLDING:
            continue
        noise = 1.4826 * np.median(np.abs(ds.qd[seg] - np.median(ds.qd[seg], axis=0)), axis=0)
        moving = (qd > np.maximum(PUSH_SPEED, 10 * noise)).any(axis=1)
        t = ds.t[seg]
        near = np.zeros(len(seg), dtype=bool)
        for th in t[moving]:
            near |= np.abs(t - th) <= PUSH_MARGIN
        out[seg] = near
    return out


def check_rows(a, diag, table):
    """RMSE per model on every row of the --check recordings (pushes at a held pose excluded)."""
    ds = dataset(a.urdf, a.fit, a.check, {**diag, "collision_like_events": []})
    pushed = pushes(ds)
    rows = ds.test_rows & ~pushed
    err = errors(a, ds, table)
    per_rec = {}
    for i, s in enumerate(ds.segments):
        r_i = rows & (ds.seg_id == i)
        if r_i.any():
            per_rec[s.name] = {"rows": int(r_i.sum()), "rows_pushed": int((pushed & (ds.seg_id == i)).sum()),
                               **{k: dict(zip(ds_names(a), rmse(v, r_i).tolist())) for k, v in err.items()}}
    return {k: rmse(v, rows) for k, v in err.items()}, per_rec, int(rows.sum()), int(pushed.sum())


def ds_names(a):
    return load_model(a.urdf).joint_names


def errors(a, ds, table) -> dict[str, np.ndarray]:
    """Residual (N, n) of each model on the data set: nominal, published, published full, diagnosed."""
    err = {}
    for key, params in (("nominal", None), ("published", a.published), ("diagnosed", Path(a.out) / "params.json")):
        err[key] = Context(ds, load_model(a.urdf, params)).e
    pub = Context(ds, load_model(a.urdf, a.published))
    Y = body_Y(pub)                                            # (N, n, n, 10)
    delta = np.zeros((ds.N, pub.n))
    for k, joint in enumerate(pub.names):
        urdf_link = li.urdf_link_inertial(a.urdf, joint)
        if urdf_link.link not in table:
            continue
        d = table[urdf_link.link] - li.dynamic_params(urdf_link.mass, urdf_link.com, urdf_link.inertia)
        delta += Y[:, :, k, :] @ d
    err["published_full"] = pub.e - delta
    return err


def print_table(title: str, names, res: dict) -> float:
    """A markdown table of the held-out RMSE per model and the diagnosed / full ratio; returns the mean ratio."""
    ratio = res["diagnosed"] / res["published_full"]
    print(f"\n{title}\n")
    print("| joint | nominal | published friction + rotor inertia | published full model | diagnosed | "
          "diagnosed / full |")
    print("|---|---|---|---|---|---|")
    for j, nm in enumerate(names):
        print(f"| {nm} | {res['nominal'][j]:.3g} | {res['published'][j]:.3g} | {res['published_full'][j]:.3g} | "
              f"{res['diagnosed'][j]:.3g} | {ratio[j]:.2f} |")
    print(f"| mean ratio | | | | | {np.mean(ratio):.2f} |")
    return float(np.mean(ratio))


def link_comparison(a, diag: dict, table: dict) -> list[dict]:
    """Per link the diagnosis changed: mass and first moment m·c of the URDF, the diagnosis (with the HAC std
    of the change and whether its 95 % interval resolves it) and the authors' table."""
    out = []
    for f in diag["findings"]:
        if f["effect"] != "link_inertial":
            continue
        entries = f.get("entries") or [(f["joint"], f["parameters"])]
        for joint, p in entries:
            urdf_link = li.urdf_link_inertial(a.urdf, joint)
            res = f["derived"].get("resolved", {})
            if "links" in res:                                   # the whole-arm form: one block per link
                res = next((r for r in res["links"] if r.get("link") == urdf_link.link), {})
            mc0 = urdf_link.mass * np.asarray(urdf_link.com, float)
            mc = p["mass"] * np.asarray(p["com"], float)
            row = table.get(urdf_link.link)
            out.append({"joint": joint, "link": urdf_link.link,
                        "mass": {"urdf": urdf_link.mass, "diagnosed": p["mass"],
                                 "std": res.get("mass", {}).get("std"), "resolved": res.get("mass", {}).get("resolved"),
                                 "authors": None if row is None else float(row[0])},
                        "first_moment": {"urdf": mc0.tolist(), "diagnosed": mc.tolist(),
                                         "std": res.get("first_moment", {}).get("std"),
                                         "resolved": res.get("first_moment", {}).get("resolved"),
                                         "authors": None if row is None else row[1:4].tolist()}})
    return out


def print_links(links: list[dict]) -> None:
    def v3(x, d=3):
        return "(" + ", ".join(f"{float(c):.{d}f}" for c in x) + ")" if x is not None else "–"
    print("\nlinks the diagnosis changed (first moment m·c [kg·m] and mass [kg]; '±' the HAC std of the "
          "change; 'resolved': its 95 % interval excludes zero)\n")
    print("| link | m·c URDF | m·c diagnosed | m·c authors | mass URDF → diagnosed (authors) |")
    print("|---|---|---|---|---|")
    for k in links:
        fm, m = k["first_moment"], k["mass"]
        pm = "" if fm["std"] is None else " ± " + v3(fm["std"])
        ms = "" if m["std"] is None else f" ± {m['std']:.2f}"
        state = "" if fm["resolved"] is None else (" resolved" if fm["resolved"] else " not resolved")
        theirs = "" if m["authors"] is None else f" ({m['authors']:.3g})"
        print(f"| {k['link']} | {v3(fm['urdf'])} | {v3(fm['diagnosed'])}{pm}{state} | {v3(fm['authors'])} | "
              f"{m['urdf']:.3g} → {m['diagnosed']:.3g}{ms}{theirs} |")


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
    ap.add_argument("--check", nargs="*", default=[], help="recordings the diagnosis never saw, all rows compared")
    a = ap.parse_args(argv)
    out = Path(a.out)
    diag = json.loads((out / "diagnosis.json").read_text())
    ds = dataset(a.urdf, a.fit, a.validate, diag)
    rows = ds.test_rows
    table = read_table(Path(a.table))
    names = ds_names(a)
    err = errors(a, ds, table)
    res = {k: rmse(v, rows) for k, v in err.items()}
    per_rec = {}                                               # each held-out recording on its own
    for i, s in enumerate(ds.segments):
        r_i = rows & (ds.seg_id == i)
        if r_i.any():
            per_rec[s.name] = {k: dict(zip(names, rmse(v, r_i).tolist())) for k, v in err.items()}
    report = {"joints": names, "rows_held_out": int(rows.sum()), "table": str(a.table), "published": str(a.published),
              "rmse": {k: dict(zip(names, v.tolist())) for k, v in res.items()},
              "diagnosed_over_published_full": dict(zip(names, (res["diagnosed"] / res["published_full"]).tolist())),
              "mean_ratio": float(np.mean(res["diagnosed"] / res["published_full"])),
              "per_recording": per_rec}
    if a.check:
        c_res, c_rec, c_rows, c_pushed = check_rows(a, diag, table)
        report["check"] = {"recordings": [str(p) for p in a.check], "rows": c_rows, "rows_pushed": c_pushed,
                           "rmse": {k: dict(zip(names, v.tolist())) for k, v in c_res.items()},
                           "diagnosed_over_published_full": dict(zip(names, (c_res["diagnosed"]
                                                                            / c_res["published_full"]).tolist())),
                           "mean_ratio": float(np.mean(c_res["diagnosed"] / c_res["published_full"])),
                           "per_recording": c_rec}
    report["links"] = link_comparison(a, diag, table)
    (out / "full_model_comparison.json").write_text(json.dumps(report, indent=2) + "\n")
    print_table(f"held out ({report['rows_held_out']} rows)", names, res)
    for rec, v in per_rec.items():
        ratio = [v["diagnosed"][j] / v["published_full"][j] for j in names]
        print(f"\n{rec}: diagnosed / published full per joint "
              + ", ".join(f"{j} {r:.2f}" for j, r in zip(names, ratio)) + f"; mean {np.mean(ratio):.2f}")
    print_links(report["links"])
    if a.check:
        ck = report["check"]
        print_table(f"checked on recordings the diagnosis never saw ({ck['rows']} rows; {ck['rows_pushed']} rows "
                    "of pushes at a held pose excluded)", names, c_res)
        for rec, v in ck["per_recording"].items():
            ratio = [v["diagnosed"][j] / v["published_full"][j] for j in names]
            print(f"{rec} ({v['rows']} rows, {v['rows_pushed']} pushed): diagnosed / published full "
                  + ", ".join(f"{r:.2f}" for r in ratio) + f"; mean {np.mean(ratio):.2f}")


if __name__ == "__main__":
    main()
