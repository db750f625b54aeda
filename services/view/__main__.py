"""``python -m escher.services.view [flags]``: ``escher view`` without the top-level entry point."""

import sys

from .cli import main

sys.exit(main())
