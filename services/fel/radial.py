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
- A lead ``h · m``: ``m`` is the target's motion per frame in the joint's own units (the
  controller estimates it, :class:`escher.services.fel.core.TargetMotion`), ``h`` how many
  frames ahead to aim. It starts at the loop delay the controller knows and is learned
  with the gain.
- Learning is normalised least mean squares on the reflex's output: crediting ``u_fb``
  to the frame it judges moves the output for that frame's input by ``rate · u_fb``,
  shared between gain and lead by how much each input made the output.
  The code is local, so a flash in the periphery moves only the periphery's gain: large
  errors, rare as they are, are not drowned by the many small ones of fixation (with the
  paper's global network they are, and its first step under-reaches by half).
- Each bump's rate starts at ``first_rate`` and settles towards ``rate`` as the bump is
  credited: the periphery, reached by flashes alone, learns in a few flashes; the fovea,
  credited every frame in pursuit, learns slowly enough not to ring with the loop it is
  part of (at a rate of 5 throughout, pursuit on the toy eye oscillated at 40-90 px).
- The learned gain never goes below minus the reflex's (``floor``): a joint may come to
  ignore an error, never to turn away from it. Two joints that see one error (pan and
  the eyes) otherwise drift apart in their gains, one negative, the other too large, their
  sum right, until they vibrate against each other.
- A ``ceiling`` on the learned gain, for pan: at 0 the joint may weaken its reflex, never
  outdo it (a joint without a lead otherwise learns a pursuit's lag as gain until the
  gaze vibrates). And an innate lead (``learn_lead`` False): pan's lead follows the
  target's flow at the loop delay, its coefficient never learned (learned, it split the
  gaze between pan and the eyes anywhere), though as an input it still takes its share
  of each credit.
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
    """``u_nn = sign · s · (w · φ(r)) + h · m``, trained by normalised LMS on the reflex's output.

    ``m`` is the target's motion in the joint's own coordinates (per frame, in units of
    ``lead_unit``), and ``h`` how many frames ahead of it to aim: the lead, learned from the
    same reflex output as the gain (its starting value is the loop delay the controller
    knows). One NLMS step over both shares each correction by how much each input made the
    output: a still target's error trains the gain, a moving one's mostly the lead."""

    def __init__(self, sign: float = -1.0, rate: float = 0.3, eps_px: float = 8.0,
                 centres: tuple[float, ...] = CENTRES, lead: float = 0.0, lead_unit: float = 1e-3,
                 first_rate: float = 2.0, settle_visits: float = 20.0, floor: float = np.inf,
                 ceiling: float = np.inf, learn_lead: bool = True) -> None:
        self.sign = float(sign)
        # The learned gain never goes below -floor (rad per px): with floor the reflex's gain,
        # the joint may come to ignore an error but never to turn away from it.
        self.floor = float(floor)
        # Nor above ceiling (rad per px): at 0 the joint may weaken its reflex, never outdo it.
        self.ceiling = float(ceiling)
        # An innate lead (learn_lead False) still takes its share of each credit; it keeps its value.
        self.learn_lead = bool(learn_lead)
        self.rate = float(rate)
        self.first_rate = float(first_rate)
        self.settle_visits = float(settle_visits)
        self.eps_px = float(eps_px)
        self.lead_unit = float(lead_unit)
        self.centres = np.asarray(centres, float)
        gaps = np.diff(self.centres)
        self.widths = np.concatenate([[gaps[0]], (gaps[:-1] + gaps[1:]) / 2, [gaps[-1]]])
        self.w = np.zeros(self.centres.size)
        self.h = np.array([float(lead)])
        self.visits = np.zeros(self.centres.size)  # credits each bump has had, weighted by φ
        self.updates = 0

    def rates(self) -> np.ndarray:
        """Each bump's learning rate: ``first_rate`` while it is new, falling towards ``rate``
        as it is credited (after ``settle_visits`` credits it is halfway). A rarely visited
        region (the periphery, which only flashes reach) keeps learning fast, one flash at a
        time; a region credited every frame (the fovea, in pursuit) settles to the slow rate,
        at which learning on line does not ring with the loop it is part of."""
        return self.rate + (self.first_rate - self.rate) / (1.0 + self.visits / self.settle_visits)

    def features(self, r: float) -> np.ndarray:
        """The normalised population code of distance ``r`` (px): sums to 1."""
        p = np.exp(-0.5 * ((abs(r) - self.centres) / self.widths) ** 2)
        code: np.ndarray = p / p.sum()
        return code

    def forward(self, s: float, r: float, motion: float = 0.0) -> tuple[float, tuple[np.ndarray, float]]:
        """The command ``u_nn`` for signal ``s`` at distance ``r`` with the target moving by
        ``motion`` per frame (joint units), and what :meth:`learn` needs.

        Under the loop delay a moving target is ahead of where it was seen by its motion
        times the delay; the lead ``h`` says how far, and the reflex's residual teaches it."""
        phi = self.features(r)
        m = motion / self.lead_unit  # in lead units, comparable with the pixels of s
        grad = np.concatenate([self.sign * s * phi, [m]])  # d u_nn / d (w, h · lead_unit)
        # |grad|² = s²|φ|² + m²: the normalisation, softened by eps for tiny inputs.
        scale = (s * s + self.eps_px ** 2) * float(phi @ phi) + m * m
        return float(self.sign * s * (self.w @ phi) + self.h[0] * motion), (grad, scale)

    def learn(self, cache: tuple[np.ndarray, float], error: float) -> None:
        """Move the output for the cached input by about ``rate · error`` (command units)."""
        grad, scale = cache
        n = self.w.size
        step = error * grad / scale
        phi = np.abs(grad[:n])
        total = phi.sum()
        self.w = np.clip(self.w + self.rates() * step[:n], -self.floor, self.ceiling)
        if self.learn_lead:
            self.h = self.h + self.rate * step[n:] / self.lead_unit
        if total > 0:
            self.visits = self.visits + phi / total
        self.updates += 1

    def gain(self, r: float) -> float:
        """The learned gain at distance ``r``, rad per px (its magnitude; the sign is innate)."""
        return float(self.w @ self.features(r))

    def weight_norm(self) -> float:
        return float(np.linalg.norm(self.w))

    def state(self) -> dict[str, np.ndarray]:
        return {"radial_w": self.w.copy(), "radial_lead": self.h.copy(), "radial_visits": self.visits.copy(),
                "radial_centres": self.centres.copy(), "updates": np.array(self.updates)}

    def load(self, state: dict[str, np.ndarray]) -> None:
        """Restore weights saved by :meth:`state`; ValueError if the code differs."""
        if "radial_w" not in state or state["radial_w"].shape != self.w.shape \
                or not np.allclose(state["radial_centres"], self.centres):
            raise ValueError("checkpoint holds another inverse model than this radial code")
        self.w = np.array(state["radial_w"], float)
        self.h = np.array(state["radial_lead"], float).reshape(1)
        self.visits = np.array(state["radial_visits"], float)
        self.updates = int(state["updates"])
