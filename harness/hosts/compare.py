"""``hosts compare``: a scenario in this project's fmpy master and in native hosts, on the same SSP."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def compare_scenario(scenario: str, out_dir: str, hosts_list=("ecos", "libcosim"), stop_time=None, step=None,
                     shim: bool = True, overrides: list[str] | None = None) -> dict:
    """Our fmpy master (cosim) vs each host on the scenario's SSP; max differences per signal.

    Rows: our row k holds the plant outputs of t_k and the observer's residual of that
    sample; every host records after each step, so the observer's residual of sample k
    is its row at t_{k+1} and the plant's outputs of t_k its row at t_k.
    """
    import tempfile

    from . import ecos, libcosim
    from ..outputs import staged_output, write_json
    from ..recording import write_csv
    from ..cosim.scenarios import run_scenario
    with tempfile.TemporaryDirectory(prefix="cobot_hosts_") as tmp:
        tmp = Path(tmp)
        s = run_scenario(scenario, tmp / "cosim", stop_time=stop_time, step=step, plot=False,
                         overrides=overrides)
        h, stop = s["step"], s["stop_time"]
        ours = _read_csv(tmp / "cosim" / "result.csv")
        n = sum(1 for k in ours if k.startswith("r["))
        name = s["observer"]
        out = {"scenario": str(scenario), "overrides": overrides or [], "step": h, "stop_time": stop,
               "observer": name, "hosts": {}}
        runs = {}
        for host in hosts_list:
            if host == "ecos":
                run = ecos.run_ecos(tmp / "cosim" / "system.ssp", stop, h, tmp / "ecos", shim=shim)
            else:
                run = libcosim.run_libcosim(tmp / "cosim" / "system.ssp", stop, h)
            runs[host] = run
            out["hosts"][host] = compare_run(ours, run, n, h, name)
        with staged_output(out_dir) as stage:
            write_json(stage / "comparison.json", out)
            for host, run in runs.items():
                write_csv(stage / f"{host}.csv", run.columns)
            write_csv(stage / "fmpy_master.csv", ours)
            _plot_compare(stage / "comparison.png", ours, runs, n, h, name)
    return out


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", names=True, deletechars="", replace_space=" ")
    return {k: np.asarray(data[k], dtype=float) for k in data.dtype.names}


def _rows_at(t_host: np.ndarray, t_want: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    idx = np.searchsorted(t_host, t_want - 0.25 * h)
    idx_c = np.minimum(idx, len(t_host) - 1)
    ok = (idx < len(t_host)) & (np.abs(t_host[idx_c] - t_want) < 0.25 * h)
    return idx_c, ok


def compare_run(ours: dict, run, n: int, h: float, observer: str) -> dict:
    """Max |host - ours| for the plant's q, qd, tau (same t) and the observer's r (one row later)."""
    T = ours["time"]
    res = {"seconds": run.seconds, "rows": len(run.time), "last_time": float(run.time[-1]),
           "exit_signal": run.exit_signal}
    idx, ok = _rows_at(run.time, T, h)
    for base in ("q", "qd", "tau"):
        A = np.column_stack([ours[f"{base}[{i + 1}]"] for i in range(n)])
        B = run.array(base, n, "plant.")
        res[f"max_abs_diff_{base}"] = float(np.abs(B[idx[ok]] - A[ok]).max())
    idx, ok = _rows_at(run.time, T + h, h)
    A = np.column_stack([ours[f"r[{i + 1}]"] for i in range(n)])
    B = run.array("r", n, f"{observer}.")
    d = np.abs(B[idx[ok]] - A[ok])
    res["max_abs_diff_r"] = float(d.max())
    res["max_abs_r"] = float(np.abs(A).max())
    res["rows_compared"] = int(ok.sum())
    cb = run.columns[f"{observer}.collision"][idx[ok]] > 0.5
    ca = ours["collision"][ok] > 0.5
    res["collision_flag_mismatches"] = int(np.count_nonzero(ca != cb))
    return res


def _plot_compare(path: Path, ours, runs, n, h, observer) -> None:
    from ..plots import plt
    T = ours["time"]
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.6 * n + 1), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axes)):
        for k, (host, run) in enumerate(runs.items()):
            idx, ok = _rows_at(run.time, T + h, h)
            d = run.columns[f"{observer}.r[{i + 1}]"][idx[ok]] - ours[f"r[{i + 1}]"][ok]
            ax.plot(T[ok], d, lw=0.8, color=f"C{k}", label=f"{host} - fmpy master")
        ax.set_ylabel(f"Δr[{i + 1}] [N·m]", fontsize=7)
        ax.tick_params(labelsize=7)
    np.atleast_1d(axes)[0].legend(fontsize=7)
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    fig.suptitle("residual: native host minus this project's fmpy master (same SSP)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
