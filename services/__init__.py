"""escher's services: one subpackage per process (see docs/ARCHITECTURE.md, "Processes").

``SERVICES`` maps each name accepted by ``escher run NAME`` to the module that
implements it (``add_arguments`` and ``run``, see :mod:`escher.service`).
"""

SERVICES: dict[str, str] = {
    "plant": "escher.services.plant.service",
    "memory": "escher.services.memory.service",
    "recorder": "escher.services.recorder.service",
    "vision": "escher.services.vision.service",
    "fel": "escher.services.fel.service",
    "oracle": "escher.services.oracle.service",
    "demo-plant": "escher.services.demo.plant",
    "demo-controller": "escher.services.demo.controller",
}
