"""The head model that more than one service needs: the lens and the head, as one description.

- :mod:`.description` — :class:`~.description.HeadDescription` (lens constants, geometry,
  joint limits, speeds and rates, one frozen pydantic model) and its YAML/JSON files
  (``deploy/heads/*.yaml``).

The plant builds its head and renders through a description; vision takes its
datasheet lens from one; the oracle takes its exact model from one. The lens curve and
the kinematics themselves still live in the plant's :mod:`escher.services.plant.lens` and
:mod:`escher.services.plant.kinematics` and are re-exported here, so readers of the head
model can import from this package only. The learning side (services/fel, services/memory)
never imports it.
"""

from escher.services.plant.kinematics import HeadConfig, JointLimits
from escher.services.plant.lens import LensModel

from .description import HeadDescription, HeadFileError, HeadSource, load_head, resolve_head

__all__ = ["HeadConfig", "HeadDescription", "HeadFileError", "HeadSource", "JointLimits", "LensModel",
           "load_head", "resolve_head"]
