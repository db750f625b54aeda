"""``python -m escher.benchmarks`` is ``escher bench``."""

import sys

from .cli import main

sys.exit(main())
