"""Measurement studies behind design choices of the observer.

prefilter.py  the prefilter at 100 Hz and 1 kHz (``study-prefilter``, docs/prefilter/)
"""
from .prefilter import run_study, write_study

__all__ = ["run_study", "write_study"]
