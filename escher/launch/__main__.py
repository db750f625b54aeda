"""``python -m escher.launch up|down|ps|logs``: the launcher without the rest of the CLI.

``escher up -d`` re-execs itself this way, so the background launcher does not depend on
the top-level ``escher`` command's other sub-commands importing cleanly.
"""

import sys

from escher.launch.cli import main

sys.exit(main())
