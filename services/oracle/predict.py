"""Delay compensation for the oracle: predict where the target will be when a command is judged.

The plain oracle is exact but aims at the target of the frame it answers. Its command
for frame k applies at ``t_k + 50 ms`` and is reached (position control, speed-limited)
by the next frame, so the first image that shows its effect is frame ``k + 2`` — and by
then a moving target has moved on: the plain oracle lags by velocity × 66.7 ms. A Smith
predictor's remedy is to control a model of the plant ahead of the delay; here the plant
model is exact already, so what remains is to predict the *target* over the delay.

:class:`TargetPredictor` fits a polynomial in time to the target's world point
(triangulated per frame from both eyes) over the last ``frames`` frames, by least
squares, and evaluates it ``lead`` frames after the newest one: order 1 is a
constant-velocity model (``--predict velocity``), order 2 constant acceleration
(``--predict acceleration``). Time is the frame number (frames are evenly spaced), so
a gap just leaves fewer points; with too few points for the order it fits the highest
order they allow (one point: it aims at that point). ``lead`` defaults to 2 frames, the
delay the loop realises (frame k's command is judged on frame k + 2); it is a parameter
so the horizon can be varied. The history starts over when the target disappears, when
only one eye sees it (its depth is then a guess, not a measurement), when the frame
numbers go back (a new run), and when a new point lies more than ``jump_m`` from where
the history put it (a new target, e.g. a flash elsewhere).

Default histories (:data:`DEFAULT_FRAMES`) are the shortest that still average
(3 points for a line, 5 for a parabola): on the pendulum and the smooth light, vision's
centroids are precise enough that a longer history's bias under acceleration costs more
than the noise it averages (measured: docs/ARCHITECTURE.md, "The head").
"""

from __future__ import annotations

from collections import deque

import numpy as np

#: ``--predict`` choices and the polynomial order each fits (None: no prediction).
PREDICTORS: dict[str, int | None] = {"none": None, "velocity": 1, "acceleration": 2}
#: History length (frames) per predictor when none is given.
DEFAULT_FRAMES = {"velocity": 3, "acceleration": 5}


class TargetPredictor:
    """Least-squares polynomial prediction of a world point, ``lead`` frames ahead of the newest."""

    def __init__(self, order: int = 1, frames: int | None = None, lead: float = 2.0,
                 jump_m: float = 0.1) -> None:
        if order not in (1, 2):
            raise ValueError(f"the predictor's order must be 1 (velocity) or 2 (acceleration), got {order}")
        frames = DEFAULT_FRAMES["velocity" if order == 1 else "acceleration"] if frames is None else frames
        if frames < order + 1:
            raise ValueError(f"an order-{order} fit needs a history of at least {order + 1} frames, got {frames}")
        if not lead >= 0:
            raise ValueError(f"the prediction lead must be >= 0 frames, got {lead}")
        if not jump_m > 0:
            raise ValueError(f"the jump threshold must be > 0 m, got {jump_m}")
        self.order = order
        self.frames = int(frames)
        self.lead = float(lead)
        self.jump_m = float(jump_m)
        self._history: deque[tuple[int, np.ndarray]] = deque()
        self.resets = 0  # times the history started over (diagnostics, tests)

    def reset(self) -> None:
        if self._history:
            self.resets += 1
        self._history.clear()

    @property
    def points(self) -> int:
        """Points in the current history."""
        return len(self._history)

    def update(self, frame: int, point: np.ndarray | None, binocular: bool = True) -> np.ndarray | None:
        """Add frame ``frame``'s point (None: unseen) and return the point to aim at (None: hold)."""
        if point is None:
            self.reset()
            return None
        p = np.asarray(point, float)
        if not binocular or (self._history and frame <= self._history[-1][0]):
            self.reset()
            if not binocular:
                return p
        while self._history and self._history[0][0] <= frame - self.frames:
            self._history.popleft()
        if self._history and float(np.linalg.norm(p - self._at(frame))) > self.jump_m:
            self.reset()
        self._history.append((frame, p))
        return self._at(frame + self.lead)

    def _at(self, frame: float) -> np.ndarray:
        """The history's fitted point at ``frame`` (its only point if it has one)."""
        newest = self._history[-1][0]
        ks = np.array([k - newest for k, _ in self._history], float)  # ≤ 0: well conditioned
        ps = np.array([p for _, p in self._history])
        order = min(self.order, len(ks) - 1)
        if order == 0:
            last: np.ndarray = ps[-1]
            return last
        coeffs, *_ = np.linalg.lstsq(np.vander(ks, order + 1), ps, rcond=None)
        fitted: np.ndarray = np.vander(np.array([frame - newest], float), order + 1)[0] @ coeffs
        return fitted


__all__ = ["DEFAULT_FRAMES", "PREDICTORS", "TargetPredictor"]
