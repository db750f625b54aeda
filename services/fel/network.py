"""The neural inverse model: a three-layer network trained on line by back-propagation.

As in the paper (§3.3): the input and output layers are linear and only normalise
(fixed scales, so the function learned does not drift as statistics change), the hidden
layer is arctangent sigmoids. Training is gradient steps with momentum (Rumelhart,
Hinton & Williams) and weight decay (every update shrinks every weight by a fixed
fraction, outside the momentum term, which keeps continuous adaptation from letting
weights degenerate: weights that no error keeps up fade back towards zero).

The feedback-error-learning update: the conventional feedback controller's output
``u_fb`` is the error of the network's output, so after the network produced
``y = f(x)`` for input ``x``, ``learn(x, cache, error)`` moves the weights along
``error * dy/dw`` (Widrow–Hoff on the output, back-propagated to the hidden layer).
"""

from __future__ import annotations

from typing import Any

import numpy as np


class Network:
    """``y = w2 · atan(W1 x' + b1) + b2`` with ``x' = x / in_scale`` and ``u = out_scale · y``."""

    def __init__(self, in_scale: np.ndarray, out_scale: float, hidden: int, rng: np.random.Generator,
                 init_out: float = 0.01) -> None:
        self.in_scale = np.asarray(in_scale, float)
        self.out_scale = float(out_scale)
        n_in = self.in_scale.size
        self.W1 = rng.normal(0.0, 1.0 / np.sqrt(n_in), (hidden, n_in))
        self.b1 = rng.normal(0.0, 0.5, hidden)
        # Output weights start small: the reflex dominates at first and the network grows in.
        self.w2 = rng.normal(0.0, init_out, hidden)
        self.b2 = 0.0
        self._v: list[Any] = [np.zeros_like(self.W1), np.zeros_like(self.b1), np.zeros_like(self.w2), 0.0]
        self.updates = 0

    @property
    def n_in(self) -> int:
        return self.in_scale.size

    def forward(self, x: np.ndarray) -> tuple[float, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The command ``u_nn`` for input ``x``, and what :meth:`learn` needs to credit it."""
        xs = np.asarray(x, float) / self.in_scale
        z = self.W1 @ xs + self.b1
        h = np.arctan(z)
        y = float(self.w2 @ h + self.b2)
        return self.out_scale * y, (xs, z, h)

    def learn(self, cache: tuple[np.ndarray, np.ndarray, np.ndarray], error: float,
              rate: float, momentum: float, decay: float) -> None:
        """One momentum step that moves the output for the cached input by ``error`` (command units)."""
        xs, z, h = cache
        delta = error / self.out_scale
        dz = delta * self.w2 / (1.0 + z * z)
        grads = [np.outer(dz, xs), dz, delta * h, delta]
        params: list[Any] = [self.W1, self.b1, self.w2, self.b2]
        for i, g in enumerate(grads):
            self._v[i] = momentum * self._v[i] + rate * g
        # Weight decay is decoupled from the momentum term: each update shrinks every
        # weight by the fraction ``decay`` (inside the momentum sum it would be scaled by
        # the learning rate and be too weak to matter at any sensible setting).
        keep = 1.0 - decay
        self.W1 = keep * params[0] + self._v[0]
        self.b1 = keep * params[1] + self._v[1]
        self.w2 = keep * params[2] + self._v[2]
        self.b2 = float(keep * params[3] + self._v[3])
        self.updates += 1

    def weight_norm(self) -> float:
        return float(np.sqrt(np.sum(self.W1**2) + np.sum(self.b1**2) + np.sum(self.w2**2) + self.b2**2))

    # ---- persistence -------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        return {
            "in_scale": self.in_scale, "out_scale": np.array(self.out_scale),
            "W1": self.W1, "b1": self.b1, "w2": self.w2, "b2": np.array(self.b2),
            "vW1": self._v[0], "vb1": self._v[1], "vw2": self._v[2], "vb2": np.array(self._v[3]),
            "updates": np.array(self.updates),
        }

    def load(self, state: dict[str, np.ndarray]) -> None:
        """Restore weights saved by :meth:`state`; raises ValueError on a shape mismatch."""
        if state["W1"].shape != self.W1.shape or state["in_scale"].shape != self.in_scale.shape:
            raise ValueError(
                f"checkpoint network is {state['W1'].shape}, this controller's is {self.W1.shape}"
            )
        self.in_scale = np.array(state["in_scale"], float)
        self.out_scale = float(state["out_scale"])
        self.W1, self.b1, self.w2 = (np.array(state[k], float) for k in ("W1", "b1", "w2"))
        self.b2 = float(state["b2"])
        self._v = [np.array(state["vW1"], float), np.array(state["vb1"], float),
                   np.array(state["vw2"], float), float(state["vb2"])]
        self.updates = int(state["updates"])
