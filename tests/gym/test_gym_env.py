"""The head as a Gymnasium environment: it passes Gymnasium's own checker, a seeded reset
replays exactly, a scripted policy tracks better than doing nothing, and close stops
every process it started."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import escher.services.gym  # noqa: F401  (registers escher/Head-v0)

pytestmark = pytest.mark.system


@pytest.fixture
def env():
    made = gym.make("escher/Head-v0", max_frames=40)
    yield made
    made.close()


def _scripted(observation: np.ndarray) -> np.ndarray:
    """A proportional law: tilt on the mean vertical error, each eye on its own horizontal
    error (pan still); errors are in half-images, steps in rad."""
    ex_l, ey_l, ex_r, ey_r = observation[:4]
    return np.array([0.0, -0.1 * (ey_l + ey_r) / 2, -0.1 * ex_l, -0.1 * ex_r], dtype=np.float32)


@pytest.mark.timeout(900)
def test_the_head_is_a_gymnasium_environment():
    """(One test, so that the stack restarts of its resets are paid once.)"""
    env = gym.make("escher/Head-v0", max_frames=30)
    try:
        check_env(env.unwrapped, skip_render_check=True)

        def episode(policy) -> tuple[list[np.ndarray], float]:
            observation, _ = env.reset(seed=11)
            seen, total = [observation], 0.0
            for _ in range(30):
                observation, reward, terminated, truncated, _ = env.step(policy(observation))
                seen.append(observation)
                total += reward
                assert not terminated
            assert truncated
            return seen, total

        still = lambda observation: np.zeros(4, dtype=np.float32)  # noqa: E731
        first, idle = episode(still)
        again, idle_again = episode(still)
        assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True)) and idle == idle_again
        _, tracked = episode(_scripted)
        print(f"return over 30 frames: still {idle:.2f}, scripted {tracked:.2f}")
        assert tracked > idle
        stack = env.unwrapped._stack
        assert stack is not None and stack.ps()["plant"]["state"] == "healthy"
    finally:
        env.close()
    assert all(row["state"] in ("exited", "stopped") for row in stack.ps().values()), stack.ps()
