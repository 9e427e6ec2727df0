"""Progress display for long commands (tqdm on stderr; silent when not a terminal and CI)."""
from __future__ import annotations

import sys

from tqdm import tqdm


def bar(iterable=None, total=None, desc: str = "", unit: str = "it", disable: bool = False):
    """A progress bar on stderr; give ``total`` (or a sized iterable) so it shows "k/N"."""
    if total is None and iterable is not None and hasattr(iterable, "__len__"):
        total = len(iterable)
    return tqdm(iterable, total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True,
                mininterval=0.5, leave=False, disable=disable)


def progress_print(verb: str):
    def report(item):
        print(f"{verb} {item}", file=sys.stderr)
    return report
