"""Size of diagnose's payload-change test (harness/diagnosis/change.py) on AR(1) noise.

The motion is the diagnosis tests' Fourier excitation of a bundled arm (the plant's trajectory, taken as
measured: the payload regressor depends on the motion only), the residual is AR(1) noise of the given
correlation times on every joint; no change anywhere. Prints, per correlation time, how often the
sup-LM test rejects "no change" at 5 % and 1 %, and the largest located change torque.

    python scripts/change_point_size.py [--model cobot6r] [--seconds 40] [--seeds 100] [--tc 0.02 0.1 0.3 1 3]
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from cobot_observer.build import model_files
from cobot_observer.diagnosis.change import change_torque, scan
from cobot_observer.diagnosis.library import Context
from cobot_observer.diagnosis.signals import Options, make_dataset
from cobot_observer.recording import read_recording, recording_columns, write_csv
from cobot_observer_core import load_model
from cobot_observer_core.plant import FOURIER, Trajectory
from scipy.signal import lfilter

MOTION = {"cobot6r": ([0.0, -0.6, 1.2, -0.5, 0.8, 0.0], [1.0, 0.6, 0.8, 1.2, 1.2, 1.5]),
          "iiwa14": ([0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0], [0.8, 0.5, 0.8, 0.6, 1.0, 0.8, 1.2])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="cobot6r", choices=sorted(MOTION))
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--tc", type=float, nargs="+", default=[0.02, 0.1, 0.3, 1.0, 3.0])
    a = ap.parse_args()
    urdf, _ = model_files(a.model)
    q0, amp = MOTION[a.model]
    traj = Trajectory(FOURIER, np.array(q0), np.array(q0), duration=1000.0, amplitude=np.array(amp),
                      frequency=0.2, harmonics=6, seed=3)
    t = np.arange(0.0, a.seconds + 1e-9, 0.01)
    q, qd = (np.array([traj(x)[i] for x in t]) for i in (0, 1))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "motion.csv"
        write_csv(path, recording_columns(t, q, qd, np.zeros_like(q)))
        ds = make_dataset([read_recording(path, len(q0))], [], len(q0), Options())
    ctx = Context(ds, load_model(urdf))
    A = ctx.payload_Y()[:, :, :4]
    dt = float(np.median(np.diff(ds.t)))
    lag = round(Options().hac_min_window / dt)
    print(f"{a.model}, {a.seconds:g} s at 100 Hz, {a.seeds} seeds, AR(1) noise of 0.05 N·m on every joint\n")
    print("| correlation time [s] | rejects at 5 % | rejects at 1 % | largest located change torque [N·m] |")
    print("|---|---|---|---|")
    for tc in a.tc:
        rho = np.exp(-dt / tc)
        ps, size = [], []
        for seed in range(a.seeds):
            e = lfilter([np.sqrt(1 - rho * rho)], [1, -rho],
                        np.random.default_rng(seed).standard_normal((ds.N, len(q0))), axis=0)
            s = scan(ds.t, ds.seg_id, A, 0.05 * e, np.full(len(q0), 20.0), lag)
            ps.append(s.p)
            size.append(float(change_torque(A, s).max()))
        ps = np.array(ps)
        print(f"| {tc:g} | {np.mean(ps < 0.05):.0%} | {np.mean(ps < 0.01):.0%} | {max(size):.3g} |")


if __name__ == "__main__":
    main()
