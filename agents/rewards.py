"""Training rewards reshaped from the env's own, for rl-zoo3's ``env_wrapper`` entry.

``F16Lateral-v0`` pays ``exp(-c)`` a step, ``c`` its tracking and surface cost: a Gaussian kernel
of the tracking error, sharp near the reference and flat far from it (at 2.2 rad of roll error it
pays 0.008 a step and its slope is 0.035 per rad), where a policy that has drifted away learns
little about the way back (BENCHMARKS.md §8e-8f). :class:`TrackingKernel` trains on another
kernel of the same cost, recovered from the reward as ``c = -ln r``, so the env and every
evaluation keep the env's reward: as an ``env_wrapper`` it sits outside the Monitor in training,
and the evaluation counts the env's reward beneath it.

A YAML entry (or ``--hyperparams``)::

    env_wrapper:
      - agents.rewards.TrackingKernel:
          kernel: laplace
"""

from __future__ import annotations

import math
from typing import Final, SupportsFloat

import gymnasium as gym

__all__ = ["TrackingKernel", "KERNELS"]

KERNELS: Final = ("gaussian", "laplace")


class TrackingKernel(gym.RewardWrapper, gym.utils.RecordConstructorArgs):
    """Reward ``exp(-c / scale)`` (``"gaussian"``, the env's own at ``scale=1``) or
    ``exp(-sqrt(c / scale))`` (``"laplace"``), with ``c = -ln r`` the env's per-step cost.

    Both stay in (0, 1] and decrease with the cost, so staying in the envelope still always
    pays and better tracking still earns more. A larger ``scale`` widens the kernel (the slope
    far from the reference grows, the premium for the last tenths of a radian shrinks); the
    Laplace kernel keeps a slope of ``1/sqrt(scale)`` at the reference and decays as
    ``exp(-|error|)`` rather than ``exp(-error^2)`` away from it.

    Parameters
    ----------
    env : gymnasium.Env
        An env whose reward is ``exp(-c)`` (``F16Lateral-v0`` and its estimator sources).
    kernel : str
        ``"gaussian"`` or ``"laplace"``.
    scale : float
        Cost scale, > 0.

    Raises
    ------
    ValueError
        On an unknown ``kernel`` or a ``scale`` that is not a finite positive number.

    Examples
    --------
    >>> import f16_env
    >>> env = TrackingKernel(gym.make("F16Lateral-v0"), kernel="laplace")
    >>> round(env.reward(math.exp(-0.25)), 6)   # c = 0.25: exp(-0.5)
    0.606531
    """

    def __init__(self, env: gym.Env, kernel: str = "laplace", scale: float = 1.0) -> None:
        if kernel not in KERNELS:
            raise ValueError(f"`kernel` must be one of {list(KERNELS)}, got {kernel!r}")
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"`scale` must be a finite number > 0, got {scale!r}")
        gym.utils.RecordConstructorArgs.__init__(self, kernel=kernel, scale=scale)
        gym.RewardWrapper.__init__(self, env)
        self.kernel = kernel
        self.scale = float(scale)

    def reward(self, reward: SupportsFloat) -> float:
        """The reshaped reward of one step.

        Parameters
        ----------
        reward : float
            The env's reward ``exp(-c)`` in (0, 1] (0 where ``c`` underflowed).
        """
        r = float(reward)
        if not 0.0 <= r <= 1.0:
            raise ValueError(f"TrackingKernel needs the env's reward exp(-cost) in [0, 1], got {r!r}")
        cost = -math.log(r) if r > 0.0 else math.inf
        scaled = cost / self.scale
        return math.exp(-scaled) if self.kernel == "gaussian" else math.exp(-math.sqrt(scaled))
