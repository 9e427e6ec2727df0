"""``python -m cobot_observer.cli``: the same as the ``cobot-observer`` console script."""
import sys

from cobot_observer.cli import main

sys.exit(main())
