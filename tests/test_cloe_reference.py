"""The CLOE estimator against flights recorded before its core was rewritten (issue #10).

``tests/data/cloe_flights.npz`` holds, for every case and law, the wrapper's outputs along two
noisy episodes of ``F16Lateral-v0`` under an LQR on ``x_hat`` (``theta_hat`` carried across the
reset, the second episode frozen for its last steps), a batched estimator with covariance
resetting and per-row resets, and one ``refine()``. Every output must match to 1e-12: a rewrite
of the core that changes an estimate fails here. Re-record (``python tests/test_cloe_reference.py
--record``) only when an estimate is meant to change, and say why in the commit.

The flights go through the env, whose ``exp``/``sin``/``cos`` come from the machine's libm and
numpy's SIMD loops, and the gradient laws' ``theta_std`` through LAPACK, whose OpenBLAS kernels
are picked by CPU: on another CPU they can differ by an ulp, which the closed loop and the stiff
gradient laws amplify (measured between two machines: up to 9e-5 relative on the gradient laws'
``theta_std``, 2e-7 on ``rpem``'s ``theta_hat``; the synthetic batch, which has no env, matched
exactly; on an AMD AVX-512 machine whose env matched, OpenBLAS's other kernels moved the gradient
laws' ``theta_std`` by 2.6e-5 relative and nothing else). The file therefore holds a fingerprint of
both, the raw env and one pseudo-inverse (:func:`fly_fingerprint`); where
this machine does not reproduce it bit for bit, the env-driven flights are compared to
:data:`OTHER_MACHINE_RTOL` instead, and the batch stays at 1e-12. The recording the rewrite was
checked against (``cloe_flights_pre_rewrite.npz``, 1e-12 on its machine) stays as the anchor,
compared to :data:`OTHER_MACHINE_RTOL`; ``cloe_flights.npz`` was re-recorded from the current
core on the CI machine, where it holds to 1e-12.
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
# recorded by the core before its rewrite (issue #10), on another machine: the anchor, to OTHER_MACHINE_RTOL
PRE_REWRITE = Path(__file__).parent / "data" / "cloe_flights_pre_rewrite.npz"
CASES = ("A", "B", "C", "D", "E")
LAWS = ("rpem", "rls", "gradient", "normalized_gradient")
EVERY = 10  # keep every 10th step (an error at any step propagates to the later ones)
OTHER_MACHINE_RTOL = 1e-3  # env-driven flights where the raw env's fingerprint differs (module docstring)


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


def fly_fingerprint() -> dict[str, np.ndarray]:
    """What this machine makes of the flights' numerics: the raw env under fixed sine actions,
    500 steps (the machine's libm), and the pseudo-inverse the gradient laws' ``theta_std`` goes
    through (LAPACK's symmetric eigensolver: OpenBLAS picks its kernels by CPU, and on an
    AVX-512 machine that is not an Intel one it picks others; measured: the same flights' gradient
    ``theta_std`` 2.6e-5 apart, every other output bit-identical)."""
    env = gym.make("F16Lateral-v0")
    env.reset(seed=0)
    states = []
    for k in range(500):
        _, _, terminated, _, info = env.step(np.array([0.3 * np.sin(0.05 * k), 0.2 * np.cos(0.03 * k)], dtype=np.float32))
        states.append(info["state"])
    # A gradient law's information matrix on synthetic data (block-sparse and ill-conditioned, as
    # a flight's is; a dense random one does not tell the kernels apart), pseudo-inverted as
    # CLOEEstimator.theta_std does.
    rng = np.random.default_rng(5)
    est = make_estimator("A", law="gradient", n_batch=1)
    z = rng.normal(0.0, 0.05, (1, 4))
    est.reset(z, x_d=np.zeros((1, 4)), tau=np.zeros((1, 4)))
    for _ in range(100):
        z = 0.9 * z + rng.normal(0.0, 0.05, (1, 4))
        est.step(z, u=rng.normal(0.0, 3.0, (1, 2)), tau=rng.normal(0.0, 0.02, (1, 4)))
    pinv = np.linalg.pinv(est._P + 1e-12 * np.eye(est.n_params), hermitian=True)
    return {"state": np.array(states), "pinv": pinv}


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
    for name, fly in (("batch", fly_batch), ("refine", fly_refine), ("fingerprint", fly_fingerprint)):
        for key, value in fly().items():
            out[f"{name}/{key}"] = value
    return out


def _load(path: Path) -> dict[str, np.ndarray]:
    if not path.exists():
        pytest.fail(f"{path} is missing: record it with `python {Path(__file__).name} --record` on the reference version")
    with np.load(path) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def recorded():
    return _load(DATA)


@pytest.fixture(scope="module")
def flights():
    """Every case and law flown once (both recordings are compared to the same flights)."""
    return {(case, law): fly_wrapper(case, law) for case in CASES for law in LAWS}


@pytest.fixture(scope="module")
def env_rtol(recorded):
    """1e-12 where this machine reproduces the recorded fingerprint bit for bit, else OTHER_MACHINE_RTOL."""
    now = fly_fingerprint()
    same = all(np.array_equal(now[key], recorded[f"fingerprint/{key}"]) for key in now)
    return 1e-12 if same else OTHER_MACHINE_RTOL


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("law", LAWS)
def test_wrapper_matches_the_recorded_flight(recorded, env_rtol, flights, case, law):
    for key, value in flights[case, law].items():
        np.testing.assert_allclose(value, recorded[f"{case}_{law}/{key}"], rtol=env_rtol, atol=1e-12 if env_rtol == 1e-12 else 1e-6,
                                   err_msg=f"{case}/{law}: {key}")  # fmt: skip


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("law", LAWS)
def test_wrapper_is_the_core_before_its_rewrite(flights, case, law):
    before = _load(PRE_REWRITE)
    for key, value in flights[case, law].items():
        np.testing.assert_allclose(value, before[f"{case}_{law}/{key}"], rtol=OTHER_MACHINE_RTOL, atol=1e-6, err_msg=f"{case}/{law}: {key}")
    np.testing.assert_array_equal(fly_batch()["theta_hat"], before["batch/theta_hat"])  # no env: bit-identical anywhere


def test_batch_matches_the_recorded_flight(recorded):
    for key, value in fly_batch().items():
        np.testing.assert_allclose(value, recorded[f"batch/{key}"], rtol=1e-12, atol=1e-12, err_msg=key)


def test_refine_matches_the_recorded_flight(recorded, env_rtol):
    for key, value in fly_refine().items():
        np.testing.assert_allclose(value, recorded[f"refine/{key}"], rtol=max(env_rtol, 1e-10), atol=1e-12, err_msg=key)


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        raise SystemExit(f"usage: python {sys.argv[0]} --record")
    DATA.parent.mkdir(exist_ok=True)
    np.savez_compressed(DATA, **scenarios())
    print(f"wrote {DATA}")
