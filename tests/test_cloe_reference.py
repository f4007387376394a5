"""The CLOE estimator against flights recorded before its core was rewritten (issue #10).

``tests/data/cloe_flights.npz`` holds, for every case and law, the wrapper's outputs along two
noisy episodes of ``F16Lateral-v0`` under an LQR on ``x_hat`` (``theta_hat`` carried across the
reset, the second episode frozen for its last steps), a batched estimator with covariance
resetting and per-row resets, and one ``refine()``. Every output must match to 1e-12: a rewrite
of the core that changes an estimate fails here. Re-record (``python tests/test_cloe_reference.py
--record``) only when an estimate is meant to change, and say why in the commit.
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import f16_env  # noqa: F401  (registers the env)
from estimators import CLOEWrapper
from estimators.cases import make_estimator
from f16_env.model import K_SEED

DATA = Path(__file__).parent / "data" / "cloe_flights.npz"
CASES = ("A", "B", "C", "D", "E")
LAWS = ("rpem", "rls", "gradient", "normalized_gradient")
EVERY = 10  # keep every 10th step (an error at any step propagates to the later ones)


def _lqr_action(x_hat, reference, limits):
    u_deg = -K_SEED @ (np.asarray(x_hat, dtype=float) - np.asarray(reference, dtype=float))
    return np.clip(u_deg / limits, -1.0, 1.0)


def fly_wrapper(case: str, law: str, steps=(250, 150), frozen_last: int = 50) -> dict[str, np.ndarray]:
    """Two episodes of the wrapped env; the outputs every ``EVERY`` steps."""
    env = CLOEWrapper(gym.make("F16Lateral-v0"), case=case, law=law, observation="flat")
    limits = env.unwrapped.action_limits
    rows: dict[str, list] = {k: [] for k in ("obs", "x_hat", "theta_hat", "theta_std", "error", "pe_level", "tau")}
    for episode, n_steps in enumerate(steps):
        obs, info = env.reset(seed=7 if episode == 0 else None)
        for k in range(n_steps):
            env.training = not (episode == 1 and k >= n_steps - frozen_last)
            obs, _, terminated, truncated, info = env.step(_lqr_action(info["x_hat"], info["reference"], limits))
            if k % EVERY == EVERY - 1 or terminated or truncated:
                rows["obs"].append(np.asarray(obs, dtype=np.float64))
                for key in ("x_hat", "theta_hat", "theta_std", "error", "tau"):
                    rows[key].append(np.asarray(info[key], dtype=np.float64))
                rows["pe_level"].append(np.array([info["pe_level"]]))
            if terminated or truncated:
                break
    return {key: np.array(value) for key, value in rows.items()}


def fly_batch() -> dict[str, np.ndarray]:
    """A batch of 3 case-E rows on synthetic data, covariance resetting, a reset of every row."""
    rng = np.random.default_rng(3)
    est = make_estimator("E", law="rpem", n_batch=3, reset_times=(0.5,), noise_cov=0.05)
    z = rng.normal(0.0, 0.05, (3, 4))
    est.reset(z, x_d=np.zeros((3, 4)), tau=np.zeros((3, 2)))
    out = {"x_hat": [], "theta_hat": [], "theta_std": [], "error": []}
    for k in range(200):
        if k == 120:
            est.reset(rng.normal(0.0, 0.05, (3, 4)), x_d=rng.normal(0.0, 0.1, (3, 4)), tau=rng.normal(0.0, 1.0, (3, 2)))
        u = rng.normal(0.0, 3.0, (3, 2))
        z = 0.9 * z + rng.normal(0.0, 0.05, (3, 4))
        est.step(z, u=u, tau=rng.normal(0.0, 1.0, (3, 2)), adapt=k < 180)
        if k % EVERY == EVERY - 1:
            out["x_hat"].append(est.x_hat)
            out["theta_hat"].append(est.theta_hat)
            out["theta_std"].append(est.theta_std)
            out["error"].append(est.error)
    return {key: np.array(value) for key, value in out.items()}


def fly_refine() -> dict[str, np.ndarray]:
    """A short case-E flight with ``refine="episode_end"``: theta_hat before and after."""
    env = CLOEWrapper(gym.make("F16Lateral-v0", max_episode_steps=300), case="E", refine="episode_end")
    limits = env.unwrapped.action_limits
    _, info = env.reset(seed=11)
    before = None
    for _ in range(300):
        before = info["theta_hat"].copy()
        _, _, terminated, truncated, info = env.step(_lqr_action(info["x_hat"], info["reference"], limits))
        if terminated or truncated:
            break
    return {"before": before, "after": np.asarray(info["theta_hat"]), "cost": np.array([info["refine_cost"]])}


def scenarios() -> dict[str, np.ndarray]:
    """Every recorded output, keyed ``<scenario>/<output>``."""
    out = {}
    for case in CASES:
        for law in LAWS:
            for key, value in fly_wrapper(case, law).items():
                out[f"{case}_{law}/{key}"] = value
    for name, fly in (("batch", fly_batch), ("refine", fly_refine)):
        for key, value in fly().items():
            out[f"{name}/{key}"] = value
    return out


@pytest.fixture(scope="module")
def recorded():
    if not DATA.exists():
        pytest.fail(f"{DATA} is missing: record it with `python {Path(__file__).name} --record` on the reference version")
    with np.load(DATA) as data:
        return {key: data[key] for key in data.files}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("law", LAWS)
def test_wrapper_matches_the_recorded_flight(recorded, case, law):
    for key, value in fly_wrapper(case, law).items():
        np.testing.assert_allclose(value, recorded[f"{case}_{law}/{key}"], rtol=1e-12, atol=1e-12, err_msg=f"{case}/{law}: {key}")


def test_batch_matches_the_recorded_flight(recorded):
    for key, value in fly_batch().items():
        np.testing.assert_allclose(value, recorded[f"batch/{key}"], rtol=1e-12, atol=1e-12, err_msg=key)


def test_refine_matches_the_recorded_flight(recorded):
    for key, value in fly_refine().items():
        np.testing.assert_allclose(value, recorded[f"refine/{key}"], rtol=1e-10, atol=1e-12, err_msg=key)


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        raise SystemExit(f"usage: python {sys.argv[0]} --record")
    DATA.parent.mkdir(exist_ok=True)
    np.savez_compressed(DATA, **scenarios())
    print(f"wrote {DATA}")
