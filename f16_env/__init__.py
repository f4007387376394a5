"""F16Lateral: a Gymnasium environment of the F-16 lateral/directional dynamics.

Importing the package registers ``F16Lateral-v0`` (and its native vector version through
``gym.make_vec(..., vectorization_mode="vector_entry_point")``).
"""

from gymnasium.envs.registration import register, registry

from f16_env import _numba_cache

_numba_cache.refresh()  # before any kernel is compiled or loaded from the cache

from f16_env.env import MAX_EPISODE_STEPS, F16LateralEnv  # noqa: E402
from f16_env.model import (  # noqa: E402
    A_MATRIX,
    B_MATRIX,
    G_SIGN_DEFAULT,
    G_SIGN_LITERAL,
    K_SEED,
    STATE_NAMES,
    THETA_NAMES,
    THETA_TRUE,
)

__all__ = [
    "F16LateralEnv",
    "F16LateralVectorEnv",
    "A_MATRIX",
    "B_MATRIX",
    "K_SEED",
    "THETA_TRUE",
    "THETA_NAMES",
    "STATE_NAMES",
    "G_SIGN_DEFAULT",
    "G_SIGN_LITERAL",
    "MAX_EPISODE_STEPS",
]

if "F16Lateral-v0" not in registry:
    register(
        id="F16Lateral-v0",
        entry_point="f16_env.env:F16LateralEnv",
        vector_entry_point="f16_env.vector_env:F16LateralVectorEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )


def __getattr__(name: str):
    # The vector env is imported lazily: most users never need it.
    if name == "F16LateralVectorEnv":
        from f16_env.vector_env import F16LateralVectorEnv

        return F16LateralVectorEnv
    raise AttributeError(f"module 'f16_env' has no attribute {name!r}")
