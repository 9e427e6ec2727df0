"""The ``cobot-observer`` command line (console script ``cobot_observer.cli:main``).

main.py      the parser, error handling and exit codes
registry.py  the list of subcommand modules
<name>.py    one subcommand each: its options (``register``) and what it prints
"""
from .main import main, make_parser

__all__ = ["main", "make_parser"]
