"""escher's services: one subpackage per process (see docs/ARCHITECTURE.md, "Processes").

Each subpackage declares its contract in ``spec.py`` (a :class:`escher.spec.ServiceSpec`)
and is registered under the ``escher.services`` entry points in pyproject.toml.
"""
