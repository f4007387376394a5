"""The native vector env against flights recorded before its step was fused (issue #10).

``tests/data/vector_env_flights.npz`` holds seeded runs of :class:`f16_env.F16LateralVectorEnv`
recorded with the step of ``ce5a43a`` (NumPy masks, resets and reference lookups around the
compiled physics): noisy, with random actions that send rows out of the envelope, short episodes
that truncate, a shared and a per-row reference, a drawn aircraft per episode, in both autoreset
modes. The step that does its bookkeeping in one compiled pass
(:func:`f16_env.simulation.finish_step`) must give the same observations, rewards, flags, clocks,
final observations and the states each termination reason names. Floats are compared to 1e-9 relative, not bit for bit:
the env's ``exp``/``sin``/``cos`` come from the machine's libm, which may differ by an ulp on
another CPU. Re-record (``python tests/test_vector_env_reference.py --record``) only when the env's
numbers are meant to change, and say why in the commit.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np

from f16_env import F16LateralVectorEnv

DATA = Path(__file__).parent / "data" / "vector_env_flights.npz"
RUNS = {
    "square_next": dict(num_envs=6, max_episode_steps=45),
    "square_same": dict(num_envs=6, max_episode_steps=45, autoreset_mode="SameStep"),
    "random_next": dict(num_envs=6, max_episode_steps=45, reference="random", reference_kwargs={"hold": 0.2}),
    "random_same": dict(num_envs=6, max_episode_steps=45, reference="random", reference_kwargs={"hold": 0.2}, autoreset_mode="SameStep"),
    "spread_next": dict(num_envs=5, theta_spread=0.2, reference="sine"),
    "spread_same": dict(num_envs=5, theta_spread=0.2, reference="sine", autoreset_mode="SameStep"),
}
STEPS = 150


def fly(kwargs: dict, seed: int) -> dict[str, np.ndarray]:
    """One seeded run: a reset with drawn states, a reset at a given state, then random actions."""
    env = F16LateralVectorEnv(**kwargs)
    n = env.num_envs
    rng = np.random.default_rng(seed)
    bias = np.where(np.arange(n) % 2 == 0, 0.8, 0.0)[:, None]  # even rows roll hard and leave the envelope
    obs = [env.reset(seed=seed)[0], env.reset(seed=seed + 1, options={"x0": np.full(4, 0.01)})[0]]
    rewards, terminated, truncated, clock, final_obs, reasons = [], [], [], [], [], []
    for _ in range(STEPS):
        o, r, te, tr, info = env.step(np.clip(rng.normal(bias, 0.6, (n, 2)), -1.5, 1.5))
        obs.append(o)
        rewards.append(r)
        terminated.append(te)
        truncated.append(tr)
        clock.append(info["time"])
        if "final_obs" in info:
            final_obs.append(np.stack([np.full(8, np.nan, np.float32) if v is None else v for v in info["final_obs"]]))
        else:
            final_obs.append(np.full((n, 8), np.nan, np.float32))
        source = info.get("final_info", info)
        reasons.append(source["termination_reason"] if "termination_reason" in source else np.full(n, "", dtype=object))
    return {
        "obs": np.array(obs), "rewards": np.array(rewards), "terminated": np.array(terminated),
        "truncated": np.array(truncated), "time": np.array(clock), "final_obs": np.array(final_obs),
        "reasons": np.array(reasons, dtype=str),
    }  # fmt: skip


def named_states(reasons: np.ndarray) -> np.ndarray:
    """The states a termination reason names (``"|beta|, |p_s|"``), ``"diverged"``, or ``""``."""
    return np.vectorize(lambda text: "diverged" if text.startswith("diverged") else ", ".join(re.findall(r"\|\w+\|", text)))(reasons)


def test_vector_env_matches_its_recorded_flights():
    recorded = np.load(DATA)
    for seed, (name, kwargs) in enumerate(RUNS.items()):
        run = fly(kwargs, seed)
        assert run["terminated"].any() and (run["truncated"].any() or name.startswith("spread")), name  # episodes end both ways
        for key, value in run.items():
            expected = recorded[f"{name}/{key}"]
            if value.dtype.kind == "f":
                np.testing.assert_allclose(value, expected, rtol=1e-9, atol=1e-12, equal_nan=True, err_msg=f"{name} {key}")
            elif key == "reasons":  # the states named (the recording's texts gave each state's value too)
                np.testing.assert_array_equal(named_states(value), named_states(expected), err_msg=name)
            else:
                np.testing.assert_array_equal(value, expected, err_msg=f"{name} {key}")


if __name__ == "__main__" and "--record" in sys.argv:
    arrays = {f"{name}/{key}": value for seed, (name, kwargs) in enumerate(RUNS.items()) for key, value in fly(kwargs, seed).items()}
    np.savez_compressed(DATA, **arrays)
    print(f"recorded {len(arrays)} arrays in {DATA}")
