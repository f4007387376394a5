"""The LQR baseline: gain against the Riccati equation, closed-loop stability, tracking."""
import gymnasium as gym
import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

import f16_env  # noqa: F401
from agents.lqr import LQRPolicy, effective_input_matrix, lqr_gain
from f16_env.model import A_MATRIX, K_SEED


def test_scalar_lqr_matches_closed_form():
    # dx/dt = a x + b u, cost q x^2 + r u^2: s = r (a + sqrt(a^2 + b^2 q / r)) / b^2, k = b s / r.
    a, b, q, r = 0.5, 2.0, 3.0, 0.7
    s = r * (a + np.sqrt(a**2 + b**2 * q / r)) / b**2
    k = lqr_gain(np.diag([a, -1, -1, -1]), np.array([[b, 0], [0, 1], [0, 0], [0, 0]]),
                 np.diag([q, 1, 1, 1]), np.diag([r, 1]))  # fmt: skip
    assert k[0, 0] == pytest.approx(b * s / r, rel=1e-10)


def test_gain_from_model_satisfies_riccati_and_stabilises():
    policy = LQRPolicy.from_model()
    b = effective_input_matrix()
    q, r = np.diag([1.0, 100.0, 1.0, 1.0]), 0.01 * np.eye(2)
    s = solve_continuous_are(A_MATRIX, b, q, r)
    np.testing.assert_allclose(policy.K, np.linalg.solve(r, b.T @ s), rtol=1e-10)
    for gamma in (0.0, 0.5, 1.0):
        assert np.linalg.eigvals(A_MATRIX - effective_input_matrix(gamma=gamma) @ policy.K).real.max() < 0


def test_seed_gain_is_default_and_maps_to_normalised_action():
    policy = LQRPolicy()
    np.testing.assert_array_equal(policy.K, K_SEED)
    x_hat = np.array([0.01, -0.02, 0.0, 0.01])
    u_deg = -K_SEED @ x_hat
    np.testing.assert_allclose(policy(x_hat, np.zeros(4)), np.clip(u_deg / [21.5, 30.0], -1, 1), rtol=1e-6)
    action, state = policy.predict(np.concatenate([x_hat, np.zeros(4)]).astype(np.float32))
    assert state is None and action.shape == (2,) and action.dtype == np.float32
    batch, _ = policy.predict({"x_hat": np.zeros((3, 4)), "reference": np.zeros((3, 4))})
    assert batch.shape == (3, 2)


def test_state_feedback_law_is_shared_and_batched():
    # The env layer's law is what the policy and the excitation design fly: one function, batched.
    from f16_env.control import state_feedback_action

    rng = np.random.default_rng(3)
    x, x_d = rng.normal(scale=0.3, size=(5, 4)), rng.normal(scale=0.3, size=(5, 4))
    limits = np.array([21.5, 30.0])
    expected = np.clip(-(x - x_d) @ K_SEED.T / limits, -1, 1)
    np.testing.assert_array_equal(state_feedback_action(x, x_d, K_SEED, limits), expected)
    assert np.any(np.abs(expected) == 1.0) and np.any(np.abs(expected) < 1.0)  # clipped and unclipped rows
    np.testing.assert_array_equal(LQRPolicy()(x, x_d), expected.astype(np.float32))
    np.testing.assert_array_equal(state_feedback_action(x[0], x_d[0], K_SEED, limits), expected[0])


@pytest.mark.parametrize("K, message", [(np.zeros((4, 2)), r"`K` must have shape \(2, 4\)"), (np.full((2, 4), np.nan), "finite")])
def test_bad_gain(K, message):
    with pytest.raises(ValueError, match=message):
        LQRPolicy(K)


def test_bad_weights():
    with pytest.raises(ValueError, match="`R` must be symmetric positive definite"):
        lqr_gain(A_MATRIX, effective_input_matrix(), np.eye(4), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"`Q` must have shape \(4, 4\)"):
        lqr_gain(A_MATRIX, effective_input_matrix(), np.eye(3), np.eye(2))


def test_noise_free_lqr_tracks_the_square_wave():
    env = gym.make("F16Lateral-v0", noise_cov=0.0)
    policy = LQRPolicy()
    _, info = env.reset(seed=0, options={"x0": np.zeros(4)})
    late = []
    for k in range(1, 3001):
        _, _, terminated, _, info = env.step(policy(info["state"], info["reference"]))
        assert not terminated
        if k % 500 == 498:  # late in each 5 s half period
            late.append((info["state"][1], info["reference"][1]))
    for phi, phi_d in late:
        assert abs(phi_d) == pytest.approx(1.0, abs=1e-6)
        assert abs(phi - phi_d) < 0.03 * abs(phi_d)  # within 3 %


def test_reward_optimal_hold_is_a_steady_state_that_trades_only_when_told():
    from f16_env.control import reward_optimal_hold
    from f16_env.dynamics import state_derivative
    from f16_env.model import G_SIGN_DEFAULT, THETA_TRUE

    hold = reward_optimal_hold(1.0)
    x, a = hold["state"], hold["action"]
    assert np.abs(state_derivative(x[None], (a * [21.5, 30.0])[None], THETA_TRUE, G_SIGN_DEFAULT)).max() < 1e-9
    assert abs(x[1] - 1.0) < 0.01 and hold["reward"] == pytest.approx(np.exp(-hold["cost"])) and hold["reward"] > 0.999
    # a heavy weight on the rates makes holding the bank's yaw rate dear: the optimum gives up roll for it
    costly_rates = reward_optimal_hold(1.0, state_cost=(1, 1, 10, 10))
    assert abs(costly_rates["state"][3]) < abs(x[3]) and abs(costly_rates["state"][1] - 1.0) > 10 * abs(x[1] - 1.0)
    with pytest.raises(ValueError, match="`roll_reference`"):
        reward_optimal_hold(float("nan"))
    with pytest.raises(ValueError, match="`state_cost`"):  # the env's own check of its arguments
        reward_optimal_hold(1.0, state_cost=(-1, 1, 1, 1))


def test_care_gain_of_an_aircraft():
    from f16_env.control import care_gain
    from f16_env.model import THETA_TRUE

    np.testing.assert_array_equal(care_gain(), LQRPolicy.from_model().K)
    np.testing.assert_array_equal(effective_input_matrix(theta=THETA_TRUE), effective_input_matrix())
    other = THETA_TRUE * np.linspace(0.6, 1.4, 22)  # another aircraft
    k = care_gain(other)
    a = np.zeros((4, 4))
    from f16_env.model import theta_to_matrices

    a, _, _ = theta_to_matrices(other)
    b = effective_input_matrix(theta=other)
    assert b[2, 0] == pytest.approx(other[12] - other[20]) and b[3, 1] == pytest.approx(other[15] - other[21])  # g_sign -1
    s = solve_continuous_are(a, b, np.diag([1.0, 100.0, 1.0, 1.0]), 0.01 * np.eye(2))
    np.testing.assert_allclose(k, np.linalg.solve(0.01 * np.eye(2), b.T @ s), rtol=1e-10)
    assert np.abs(k - care_gain()).max() > 1.0  # the design follows the aircraft
    with pytest.raises(ValueError, match="no LQR gain for this `theta`"):
        care_gain(np.zeros(22))  # no input reaches the state
    with pytest.raises(ValueError, match="`theta` must be 22 finite numbers"):
        care_gain(np.full(22, np.nan))


def test_adaptive_lqr_redesigns_from_the_observed_theta():
    from agents.lqr import AdaptiveLQRPolicy
    from f16_env.control import care_gain
    from f16_env.model import THETA_TRUE

    policy = AdaptiveLQRPolicy(tolerance=0.01)
    x, x_d = np.array([0.01, -0.2, 0.05, 0.0]), np.array([0.0, 0.3, 0.0, 0.0])
    other = THETA_TRUE * np.linspace(0.6, 1.4, 22)
    obs = np.stack([np.concatenate([x, x_d, THETA_TRUE]), np.concatenate([x, x_d, other])])
    actions, state = policy.predict(obs)
    assert state is None and actions.shape == (2, 2) and actions.dtype == np.float32
    np.testing.assert_allclose(actions[0], LQRPolicy.from_model()(x, x_d), rtol=1e-6)
    np.testing.assert_allclose(actions[1], LQRPolicy(care_gain(other))(x, x_d), rtol=1e-6)
    assert np.abs(actions[0] - actions[1]).max() > 1e-3 and policy.redesigns == 2
    # a change within the tolerance keeps each row's design; a larger one designs again
    obs[1, 8:] = other * 1.005
    policy.predict(obs)
    assert policy.redesigns == 2
    obs[1, 8:] = other * 1.05
    policy.predict(obs)
    assert policy.redesigns == 3
    np.testing.assert_array_equal(policy.gain(obs[1, 8:], 1), care_gain(other * 1.05))
    # each entry of the design model is watched at its own size: the small rudder-on-roll-rate
    # input entry (theta[13], 0.14 against A's 30.6) moving by 5 % designs again, the nonlinear
    # terms the linear design does not see (theta[16:20]) do not
    moved = obs[1, 8:].copy()
    moved[13] *= 1.05
    policy.gain(moved, 1)
    assert policy.redesigns == 4
    np.testing.assert_array_equal(policy.gain(moved, 1), care_gain(moved))
    moved[16:20] *= 2.0
    policy.gain(moved, 1)
    assert policy.redesigns == 4
    # an estimate with no stabilising design keeps the gain flown so far (the nominal one at first)
    fresh = AdaptiveLQRPolicy()
    cold = np.concatenate([x, x_d, np.zeros(22)])
    np.testing.assert_allclose(fresh.predict(cold[None])[0][0], LQRPolicy.from_model()(x, x_d), rtol=1e-6)
    assert fresh.fallbacks == 1 and fresh.redesigns == 0
    fresh.predict(np.concatenate([x, x_d, other])[None])
    fresh.predict(cold[None])
    assert fresh.fallbacks == 2
    np.testing.assert_array_equal(fresh.gain(np.zeros(22)), care_gain(other))
    # a flight's start forgets the row's design; dict observations read the same
    policy.predict(obs, episode_start=np.array([False, True]))
    assert policy.redesigns == 5
    as_dict = {"x_hat": obs[:, :4], "reference": obs[:, 4:8], "theta_hat": obs[:, 8:]}
    np.testing.assert_array_equal(policy.predict(as_dict)[0], policy.predict(obs)[0])
    with pytest.raises(ValueError, match="30 entries"):
        policy.predict(np.zeros((2, 8)))
    with pytest.raises(ValueError, match="`tolerance`"):
        AdaptiveLQRPolicy(tolerance=-1.0)


def test_controllers_by_name():
    from agents.lqr import AdaptiveLQRPolicy, CONTROLLERS, make_controller

    assert set(CONTROLLERS) == {"lqr", "lqr_care", "lqr_adaptive"}
    np.testing.assert_array_equal(make_controller("lqr").K, K_SEED)
    np.testing.assert_array_equal(make_controller("lqr_care").K, LQRPolicy.from_model().K)
    assert isinstance(make_controller("lqr_adaptive"), AdaptiveLQRPolicy)
    with pytest.raises(ValueError, match="`name` must be one of"):
        make_controller("pid")
