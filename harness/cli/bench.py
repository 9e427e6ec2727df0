"""``cobot-observer bench [--quick] --out DIR`` -> DIR/bench.json, DIR/bench.md."""
from __future__ import annotations

import sys


def _cmd_bench(a) -> int:
    from ..bench.run import markdown, run_bench
    from ..outputs import staged_output, write_json

    def log(msg: str) -> None:
        from tqdm import tqdm
        tqdm.write(f"bench: {msg}", file=sys.stderr)

    from pathlib import Path

    from ..errors import UserError
    if Path(a.out).exists() and not Path(a.out).is_dir():
        raise UserError(f"--out {a.out} exists and is not a folder")
    command = "cobot-observer bench" + (" --quick" if a.quick else "") + f" --out {a.out}"
    res = run_bench(quick=a.quick, log=log)
    res["command"] = command
    with staged_output(a.out) as stage:
        write_json(stage / "bench.json", res)
        (stage / "bench.md").write_text(markdown(res, command))
    for t in res["targets"]:
        print(f"{'PASS' if t['pass'] else 'FAIL'}  {t['what']}: {t['measured']:.4g} {t['unit']} "
              f"(target {t['op']} {t['target']:g}; {t['detail']})")
    if a.quick:
        print("quick run: short co-simulations do not amortise start-up; judge the targets on the full run")
    print(f"wrote {a.out}/bench.json, bench.md")
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmark the observer (FMU step, offline, co-simulation, memory)")
    p.add_argument("--quick", action="store_true", help="fewer steps and samples (a smoke run, minutes -> s)")
    p.add_argument("--out", required=True, help="output folder for bench.json and bench.md")
    p.set_defaults(func=_cmd_bench)
