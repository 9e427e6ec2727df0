"""``cobot-observer bench``: the observer's speed and memory (docs/bench.md).

run.py         the sections, targets and bench.md
trivial_fmus/  pythonfmu slaves with the observer's interface and no work (the wrapper's floor)
"""
from .run import markdown, run_bench

__all__ = ["markdown", "run_bench"]
