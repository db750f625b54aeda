"""``python -m escher.services.recorder record|play|info|export ...``."""

import sys

from .cli import main

sys.exit(main())
