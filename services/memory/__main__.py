"""``python -m escher.services.memory [flags]``: the memory service, also before it is
listed in :data:`escher.services.SERVICES` (then ``escher run memory`` is the same)."""

import sys

from escher import service
from escher.services import SERVICES

SERVICES.setdefault("memory", "escher.services.memory.service")
sys.exit(service.main("memory", sys.argv[1:]))
