"""An inverse model with a local (population-coded) representation of the image error.

The paper allows any function approximator as the neural inverse model ("MLP, CMAC or
RBF would be acceptable", §3.3); this one is a radial-basis population code, chosen for
how it learns from the reflex, not for knowing the lens:

- The output is ``u_nn = sign · s · g(r)``, the joint's own signal ``s`` (px) times a
  gain ``g`` (rad per px) that depends on the error's distance ``r`` from the image
  centre. That assumes only what any lens mounted on its axis gives: the image-to-joint
  map is symmetric about the centre. It does not assume the curve: ``g(r)`` is learned
  as a sum of Gaussian bumps ``w · φ(r)`` over ``r``, spaced more densely near the centre.
  So the output is exactly zero at zero error (no drift at rest, and no motion in a
  redundant joint's null space driven by an offset).
- Learning is normalised least mean squares on the reflex's output: crediting ``u_fb``
  to the frame it judges moves the output for that frame's input by ``rate · u_fb``.
  The code is local, so a flash in the periphery moves only the periphery's gain: large
  errors, rare as they are, are not drowned by the many small ones of fixation (with the
  paper's global network they are, and its first step under-reaches by half).
- ``eps_px`` softens the normalisation for tiny errors, where ``u_fb`` is mostly
  centroid noise.

The controller decides *when* to credit (:class:`escher.services.fel.core.FelController`:
only once the joint has reached the command the frame judges). Learn and recall are
separate verbs: :meth:`forward` never changes anything.
"""

from __future__ import annotations

import numpy as np

# Centres of the bumps along r (px), denser near the image centre where the gain changes
# fastest on a foveated sensor; the last one sits at the image circle's edge.
CENTRES = (0.0, 10.0, 22.0, 36.0, 52.0, 72.0, 96.0, 124.0, 156.0, 192.0, 232.0)


class RadialLearner:
    """``u_nn = sign · s · (w · φ(r))``, trained by normalised LMS on the reflex's output."""

    def __init__(self, sign: float = -1.0, rate: float = 5.0, eps_px: float = 8.0,
                 centres: tuple[float, ...] = CENTRES) -> None:
        self.sign = float(sign)
        self.rate = float(rate)
        self.eps_px = float(eps_px)
        self.centres = np.asarray(centres, float)
        gaps = np.diff(self.centres)
        self.widths = np.concatenate([[gaps[0]], (gaps[:-1] + gaps[1:]) / 2, [gaps[-1]]])
        self.w = np.zeros(self.centres.size)
        self.v = np.zeros(self.centres.size)
        self.updates = 0

    def features(self, r: float) -> np.ndarray:
        """The normalised population code of distance ``r`` (px): sums to 1."""
        p = np.exp(-0.5 * ((abs(r) - self.centres) / self.widths) ** 2)
        return p / p.sum()

    def forward(self, s: float, r: float, flow: float = 0.0) -> tuple[float, tuple[np.ndarray, float]]:
        """The command ``u_nn`` for signal ``s`` at distance ``r`` with the target's own image
        motion ``flow`` (px per frame, along the signal's axis), and what :meth:`learn` needs.

        The flow term ``flow · (v · φ(r))`` is the predictive path: under the loop delay a
        moving target is ahead of where it was seen, by its motion times the delay, and the
        reflex's residual teaches how far."""
        phi = self.features(r)
        grad = self.sign * np.concatenate([s * phi, flow * phi])  # d u_nn / d (w, v)
        # |grad|² = (s² + flow²) |φ|²: the normalisation, softened by eps for tiny inputs.
        scale = (s * s + flow * flow + self.eps_px ** 2) * float(phi @ phi)
        return float(grad @ np.concatenate([self.w, self.v])), (grad, scale)

    def learn(self, cache: tuple[np.ndarray, float], error: float) -> None:
        """Move the output for the cached input by about ``rate · error`` (command units)."""
        grad, scale = cache
        step = self.rate * error * grad / scale
        n = self.w.size
        self.w = self.w + step[:n]
        self.v = self.v + step[n:]
        self.updates += 1

    def gain(self, r: float) -> float:
        """The learned gain at distance ``r``, rad per px (its magnitude; the sign is innate)."""
        return float(self.w @ self.features(r))

    def weight_norm(self) -> float:
        return float(np.linalg.norm(np.concatenate([self.w, self.v])))

    def state(self) -> dict[str, np.ndarray]:
        return {"radial_w": self.w.copy(), "radial_v": self.v.copy(), "radial_centres": self.centres.copy(),
                "updates": np.array(self.updates)}

    def load(self, state: dict[str, np.ndarray]) -> None:
        """Restore weights saved by :meth:`state`; ValueError if the code differs."""
        if "radial_w" not in state or state["radial_w"].shape != self.w.shape \
                or not np.allclose(state["radial_centres"], self.centres):
            raise ValueError("checkpoint holds another inverse model than this radial code")
        self.w = np.array(state["radial_w"], float)
        self.v = np.array(state["radial_v"], float)
        self.updates = int(state["updates"])
