"""The head as a Gymnasium environment (:mod:`.env`), registered on import::

    import gymnasium
    import escher.services.gym  # registers escher/Head-v0

    env = gymnasium.make("escher/Head-v0", max_frames=300)

(or ``gymnasium.make("escher.services.gym:escher/Head-v0")``, which imports it first).
"""

from gymnasium.envs.registration import register, registry

if "escher/Head-v0" not in registry:
    register(id="escher/Head-v0", entry_point="escher.services.gym.env:HeadEnv")
