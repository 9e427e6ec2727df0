"""``cobot-observer build [--model M | --urdf U] [--params P] [--out DIR] [--kind observer|plant] [--native]``."""
from __future__ import annotations

from ..errors import UserError


def _cmd_build(a) -> int:
    from ..build import build
    from ..progress import progress_print

    # --native alone builds the native observer FMU only; with --kind also those pythonfmu FMUs
    kinds = a.kind if a.kind is not None else ([] if a.native else ["observer", "plant"])
    built = build(model=a.model, urdf=a.urdf, params=a.params, out_dir=a.out,
                  kinds=tuple(kinds), progress=progress_print("built"))
    if a.native:
        from ..native.fmu import build_native
        built += build_native(model=a.model, urdf=a.urdf, params=a.params, out_dir=a.out,
                              progress=progress_print("built"))
    if not built:
        raise UserError("nothing was built")
    return 0


def register(sub) -> None:
    p = sub.add_parser("build", help="build CollisionObserver/ArmPlant FMUs into build/")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--model", help="a bundled model in models/ (default: all)")
    g.add_argument("--urdf", help="any URDF with revolute joints")
    p.add_argument("--params", help="parameter file for --urdf or to override a model's")
    p.add_argument("--out", default="build", help="output folder (default build/)")
    p.add_argument("--kind", action="append", choices=["observer", "plant"],
                   help="which FMU(s) (default both)")
    p.add_argument("--native", action="store_true",
                   help="build CollisionObserver_<model>_native.fmu: the observer in C, no Python needed "
                        "in the host (docs/native_fmu.md); alone, only that FMU")
    p.set_defaults(func=_cmd_build, kind=None)
