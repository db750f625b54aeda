"""A docker-compose-style process launcher for escher stacks.

A stack file in the Compose format (``services``, ``command``, ``environment``,
``depends_on`` with conditions, ``restart``, ``healthcheck``) is run as child processes,
one per service, each in its own process group; escher-only settings live under
``x-escher`` so the same file stays valid for ``docker compose``. Health in escher means
"the service's Zenoh liveliness token is present".

Modules: :mod:`.stack` (parse and validate), :mod:`.interpolate` (``${VAR:-x}``),
:mod:`.graph` (order), :mod:`.supervisor` (run), :mod:`.process` (one child),
:mod:`.health` (liveliness and probe health), :mod:`.state` (state file, process groups),
:mod:`.output` (log multiplexer), :mod:`.control` (down/ps/logs), :mod:`.cli`.
"""

from escher.launch.stack import Service, Stack, load_stack
from escher.launch.supervisor import Supervisor, UpOptions

__all__ = ["Service", "Stack", "Supervisor", "UpOptions", "load_stack"]
