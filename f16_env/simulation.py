"""The environment's per-step numerics, shared by the single and the vector environment.

One fused, batch-first numba kernel clips and scales the action, computes the reward
``exp(-cost)`` from the pre-step state, integrates the aircraft over the step (RK4, input
held), adds the sensor noise and checks the safe envelope. The single env is a batch of one over it;
a vector env of :data:`PARALLEL_MIN_ROWS` aircraft or more is split into one block of rows per
numba thread (the rows are independent, so the numbers are the same either way). The vector env
then does its bookkeeping in a second compiled call (:func:`finish_step`: autoresets, episode
ends with their termination codes, references, observations). A termination is a code
(:func:`termination_codes`: the states outside the envelope, or a divergence) that
:func:`termination_texts` names.
"""

from __future__ import annotations

from typing import Final

import numba
import numpy as np

from f16_env.dynamics import _rk4_row
from f16_env.model import N_INPUT, N_STATE, STATE_NAMES, STATE_UNITS

__all__ = [
    "STATUS_OK",
    "STATUS_ENVELOPE",
    "STATUS_DIVERGED",
    "PARALLEL_MIN_ROWS",
    "batch_step",
    "check_actions",
    "finish_step",
    "observe_rows",
    "KernelChooser",
    "start_rows",
    "termination_reason",
    "termination_reasons",
    "termination_codes",
    "termination_texts",
    "CODE_DIVERGED",
]

STATUS_OK: Final = 0
STATUS_ENVELOPE: Final = 1
STATUS_DIVERGED: Final = 2
# A termination's code (see termination_codes): 0 for none, bit j for |x_j| over its bound, or this.
CODE_DIVERGED: Final = 1 << N_STATE
# Batches of at least this many aircraft may be stepped on all of numba's threads (below it, the
# threads' start-up costs more than they save; measured on 2 cores); the vector env lets a
# KernelChooser decide by measured time. Set NUMBA_NUM_THREADS=1 (or numba.set_num_threads(1))
# where processes share the cores anyway: SubprocVecEnv, Ray workers, pytest-xdist.
PARALLEL_MIN_ROWS: Final = 128


@numba.njit(cache=True)
def _first_bad_action(actions):
    for i in range(actions.shape[0]):
        for j in range(actions.shape[1]):
            if not np.isfinite(actions[i, j]):
                return i
    return -1


@numba.njit(cache=True)
def _step_rows(
    lo, hi, x, u, z, actions, limits, dt, theta, g_sign, chol, std_normal, x_ref, q_cost, r_cost, rate_cost,
    envelope, x_out, u_out, z_out, reward_out, status_out,
):  # fmt: skip
    """Rows ``lo <= i < hi`` of :func:`batch_step`, one aircraft after the other.

    Row i of ``x``, ``u``, ``z`` is read before row i of the outputs is written, so each output
    may be the same array as its input (the step in place).
    """
    shared = theta.shape[0] == 1
    x_next = np.empty(N_STATE)
    for i in range(lo, hi):
        # Reward exp(-cost) from the pre-step state, the clipped action and its change since
        # the previous step's deflection u (zeros after a reset).
        cost = 0.0
        for j in range(N_INPUT):
            a = min(1.0, max(-1.0, actions[i, j]))
            change = a - u[i, j] / limits[j]
            u_out[i, j] = a * limits[j]  # after its read of u[i, j]: u_out may be u
            cost += r_cost[j] * a * a + rate_cost[j] * change * change
        for j in range(N_STATE):
            err = x[i, j] - x_ref[i, j]
            cost += q_cost[j] * err * err
        # Bounded in (0, 1]: every step inside the envelope earns a positive reward, so leaving
        # the envelope (which ends the episode) never pays; lower cost still means more reward.
        reward_out[i] = np.exp(-cost)
        _rk4_row(x[i], u_out[i], dt, theta[0] if shared else theta[i], g_sign, x_next)
        status = STATUS_OK
        for j in range(N_STATE):
            if not np.isfinite(x_next[j]):
                status = STATUS_DIVERGED
        if status == STATUS_DIVERGED:
            # Keep the last finite state and measurement: nothing non-finite leaves the env.
            for j in range(N_STATE):
                x_out[i, j] = x[i, j]
                z_out[i, j] = z[i, j]
            status_out[i] = status
            continue
        for j in range(N_STATE):
            x_out[i, j] = x_next[j]
            if abs(x_next[j]) > envelope[j]:
                status = STATUS_ENVELOPE
        status_out[i] = status
        # Measurement z = x + L w, w ~ N(0, I), L the lower Cholesky factor of R.
        for j in range(N_STATE):
            acc = x_next[j]
            for k in range(j + 1):
                acc += chol[j, k] * std_normal[i, k]
            z_out[i, j] = acc


@numba.njit(cache=True)
def _batch_step(
    x, u, z, actions, limits, dt, theta, g_sign, chol, std_normal, x_ref, q_cost, r_cost, rate_cost, envelope,
    x_out, u_out, z_out, reward_out, status_out,
):  # fmt: skip
    _step_rows(
        0, x.shape[0], x, u, z, actions, limits, dt, theta, g_sign, chol, std_normal, x_ref, q_cost, r_cost,
        rate_cost, envelope, x_out, u_out, z_out, reward_out, status_out,
    )  # fmt: skip


@numba.njit(cache=True, parallel=True)
def _batch_step_parallel(
    x, u, z, actions, limits, dt, theta, g_sign, chol, std_normal, x_ref, q_cost, r_cost, rate_cost, envelope,
    x_out, u_out, z_out, reward_out, status_out, n_blocks,
):  # fmt: skip
    # The rows are independent: one contiguous block of rows per thread.
    n = x.shape[0]
    for b in numba.prange(n_blocks):
        _step_rows(
            b * n // n_blocks, (b + 1) * n // n_blocks, x, u, z, actions, limits, dt, theta, g_sign, chol,
            std_normal, x_ref, q_cost, r_cost, rate_cost, envelope, x_out, u_out, z_out, reward_out, status_out,
        )  # fmt: skip


@numba.njit(cache=True, inline="always")
def _start_row(i, x0, std_normal, chol, x, z, u):
    """Row ``i`` starts an episode at state ``x0`` (4,): its first measurement ``z = x0 + L w``
    (``w = std_normal``, as in the step) and a zero previous input."""
    for j in range(N_STATE):
        x[i, j] = x0[j]
    for j in range(N_STATE):
        acc = x0[j]
        for m in range(j + 1):
            acc += chol[j, m] * std_normal[m]
        z[i, j] = acc
    for j in range(N_INPUT):
        u[i, j] = 0.0


@numba.njit(cache=True, inline="always")
def _observe_row(i, step, table, table_row, table_start, z, x_ref, obs):
    """Row ``i``'s reference at its clock ``step``, read from its table, and its observation
    ``[z, x_ref]`` (float32)."""
    k = step - table_start[i]
    row = table_row[i]
    for j in range(N_STATE):
        value = table[row, k, j]
        x_ref[i, j] = value
        obs[i, j] = z[i, j]
        obs[i, N_STATE + j] = value


@numba.njit(cache=True)
def _start_rows(rows, x0, chol, std_normal, x, z, u, steps):
    for k in range(rows.shape[0]):
        _start_row(rows[k], x0[k], std_normal[k], chol, x, z, u)
        steps[rows[k]] = 0


@numba.njit(cache=True, inline="always")
def _termination_code(status, x, envelope):
    """:func:`termination_codes` of one aircraft, compiled for :func:`finish_step`; ``x`` (4,)."""
    if status == STATUS_DIVERGED:
        return CODE_DIVERGED
    code = 0
    if status == STATUS_ENVELOPE:
        for j in range(N_STATE):
            if abs(x[j]) > envelope[j]:
                code |= 1 << j
    return code


def termination_codes(status: np.ndarray, x: np.ndarray, envelope: np.ndarray) -> np.ndarray:
    """Each aircraft's termination as a code: 0 (flying on), the sum of ``2**j`` over the states
    ``j`` outside the envelope, or :data:`CODE_DIVERGED`; :func:`termination_texts` names them.

    One code for both envs: the vector env's compiled step calls the same row function
    (``_termination_code``) that this loops over.

    Parameters
    ----------
    status : int array (n,)
        ``STATUS_*`` of each aircraft.
    x : array (n, 4)
        Their states.
    envelope : array (4,)
        The safe envelope.

    Returns
    -------
    int array (n,)
        The codes.
    """
    status = np.asarray(status, dtype=np.int64)
    x = np.ascontiguousarray(x, dtype=np.float64).reshape(status.shape[0], N_STATE)
    codes = np.empty(status.shape[0], dtype=np.int64)
    _termination_codes(status, x, np.asarray(envelope, dtype=np.float64), codes)
    return codes


@numba.njit(cache=True)
def _termination_codes(status, x, envelope, out):
    for i in range(status.shape[0]):
        out[i] = _termination_code(status[i], x[i], envelope)


def termination_texts(envelope: np.ndarray, names: tuple[str, ...] = STATE_NAMES, units: tuple[str, ...] = STATE_UNITS) -> np.ndarray:
    """The reason of every termination code, an object array indexed by the code.

    Parameters
    ----------
    envelope : array (4,)
        The safe envelope.
    names, units : tuples of str
        State names and units.

    Returns
    -------
    object array (``CODE_DIVERGED + 1``,)
        ``""`` for code 0, ``"left the safe envelope: |beta| > 1 rad"`` (every state outside,
        with its bound) for the envelope's codes, and the divergence's reason.

    Examples
    --------
    >>> texts = termination_texts(np.array([1.0, 3.0, 10.0, 10.0]))
    >>> str(texts[0b0101])
    'left the safe envelope: |beta| > 1 rad, |p_s| > 10 rad/s'
    """
    bound = np.asarray(envelope, dtype=float).tolist()
    texts = np.empty(CODE_DIVERGED + 1, dtype=object)
    texts[0] = ""
    for code in range(1, CODE_DIVERGED):
        over = [f"|{names[j]}| > {bound[j]:.3g} {units[j]}" for j in range(N_STATE) if code >> j & 1]
        texts[code] = "left the safe envelope: " + ", ".join(over)
    texts[CODE_DIVERGED] = "diverged: the integration produced a non-finite state"
    return texts


@numba.njit(cache=True)
def finish_step(
    restart, x0, std_normal, chol, steps, max_steps, envelope, status, reward, terminated, truncated, ended,
    code, table, table_row, table_start, x, z, u, x_ref, obs,
):  # fmt: skip
    """The vector env's step after the physics and the clocks, compiled.

    Each row either restarts (an episode that ended on the previous step, in ``NEXT_STEP``
    autoreset: its simulated step is discarded, its reward is 0 and its flags False) or flags
    the end of its episode (``terminated``: it left the envelope or diverged; ``truncated``: its
    clock reached ``max_steps``). Then every row reads its reference at its clock and forms its
    observation.

    Parameters
    ----------
    restart : bool array (n,)
        The rows that start a new episode in this step.
    x0, std_normal : arrays (k, 4)
        Initial states and first measurement noise of the ``k`` restarting rows, in row order.
    chol : array (4, 4)
        Lower Cholesky factor of the noise covariance R.
    steps : int array (n,)
        Every row's clock after this step (0 for the restarting rows).
    max_steps : int
        Truncation length.
    envelope : array (4,)
        The safe envelope.
    status : int array (n,)
        The physics' ``STATUS_*`` of every row; set to ``STATUS_OK`` for the restarting rows.
    reward : array (n,)
        The physics' rewards; zeroed for the restarting rows.
    terminated, truncated, ended : bool arrays (n,)
        Outputs: the episode ends (``ended`` is either).
    code : int array (n,)
        Output: each row's termination code (:func:`termination_codes`; 0 where it did not
        terminate).
    table, table_row, table_start
        The references' tables and where each row reads (:meth:`f16_env.references.ReferenceBatch.tables`).
    x, z, u : arrays (n, 4), (n, 4), (n, 2)
        State, measurement and applied input after the physics; restarting rows are overwritten.
    x_ref : array (n, 4)
        Output: every row's reference at its clock.
    obs : float32 array (n, 8)
        Output: the observations ``[z, x_ref]``.

    Returns
    -------
    n_terminated, n_ended : int
        How many rows terminated, and how many ended either way.
    """
    n_terminated = 0
    n_ended = 0
    k = 0  # the restarting rows' draws, in row order
    for i in range(steps.shape[0]):
        if restart[i]:
            _start_row(i, x0[k], std_normal[k], chol, x, z, u)
            k += 1
            status[i] = STATUS_OK
            reward[i] = 0.0
            terminated[i] = False
            truncated[i] = False
        else:
            terminated[i] = status[i] != STATUS_OK
            truncated[i] = steps[i] >= max_steps and not terminated[i]
        code[i] = _termination_code(status[i], x[i], envelope)
        ended[i] = terminated[i] or truncated[i]
        n_terminated += terminated[i]
        n_ended += ended[i]
    # A loop of its own: one pass doing both took 87 us for 8192 rows against 64 for the two.
    for i in range(steps.shape[0]):
        _observe_row(i, steps[i], table, table_row, table_start, z, x_ref, obs)
    return n_terminated, n_ended


@numba.njit(cache=True)
def observe_rows(rows, steps, table, table_row, table_start, z, x_ref, obs):
    """Rows ``rows`` of a batch read their reference at their clock and form their observation.

    Parameters
    ----------
    rows : int array (k,)
        The rows (the others are left as they are).
    steps : int array (n,)
        Every row's clock.
    table, table_row, table_start
        The references' tables and where each row reads (:meth:`f16_env.references.ReferenceBatch.tables`).
    z : array (n, 4)
        Measurements.
    x_ref : array (n, 4)
        Output: the rows' references.
    obs : float32 array (n, 8)
        Output: the rows' observations ``[z, x_ref]``.
    """
    for k in range(rows.shape[0]):
        i = rows[k]
        _observe_row(i, steps[i], table, table_row, table_start, z, x_ref, obs)


def start_rows(
    rows: np.ndarray, x0: np.ndarray, *, chol: np.ndarray, std_normal: np.ndarray,
    x: np.ndarray, z: np.ndarray, u: np.ndarray, steps: np.ndarray,
) -> None:  # fmt: skip
    """Start new episodes on some rows of a batch, in place: state, first measurement, clock.

    Parameters
    ----------
    rows : int array (k,)
        The rows.
    x0 : array (k, 4)
        Their initial states.
    chol : array (4, 4)
        Lower Cholesky factor of the noise covariance R.
    std_normal : array (k, 4)
        Standard normal draws of their first measurement noise.
    x, z : arrays (n, 4)
        State and measurement of the batch; rows ``rows`` are overwritten.
    u : array (n, 2)
        Applied input; rows ``rows`` are zeroed.
    steps : int array (n,)
        Step counters; rows ``rows`` are zeroed.
    """
    _start_rows(np.ascontiguousarray(rows, dtype=np.int64), np.ascontiguousarray(x0, dtype=np.float64), chol, std_normal, x, z, u, steps)


def check_actions(actions: np.ndarray, n_batch: int) -> np.ndarray:
    """Return ``actions`` as a C-contiguous float64 ``(n_batch, 2)`` array.

    Parameters
    ----------
    actions : array-like
        Shape (2,) for a single env, (n_batch, 2) for a vector env.
    n_batch : int
        Number of aircraft.

    Raises
    ------
    ValueError
        If the shape is wrong or an entry is NaN or infinite (the message names the entry).
    """
    try:
        arr = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"`action` must be numeric with shape {(n_batch, 2) if n_batch > 1 else (2,)}: {err}") from None
    expected = (n_batch, N_INPUT) if n_batch > 1 else (N_INPUT,)
    if arr.shape != expected:
        raise ValueError(f"`action` must have shape {expected}, got {arr.shape}")
    arr = np.ascontiguousarray(arr.reshape(n_batch, N_INPUT))
    bad = _first_bad_action(arr)
    if bad >= 0:
        where = f" (sub-environment {bad})" if n_batch > 1 else ""
        raise ValueError(f"`action` must be finite, got {arr[bad].tolist()}{where}")
    return arr


def batch_step(
    x: np.ndarray,
    u: np.ndarray,
    z: np.ndarray,
    actions: np.ndarray,
    *,
    limits: np.ndarray,
    dt: float,
    theta: np.ndarray,
    g_sign: float,
    chol: np.ndarray,
    std_normal: np.ndarray,
    x_ref: np.ndarray,
    q_cost: np.ndarray,
    r_cost: np.ndarray,
    rate_cost: np.ndarray,
    envelope: np.ndarray,
    x_out: np.ndarray,
    u_out: np.ndarray,
    z_out: np.ndarray,
    reward_out: np.ndarray,
    status_out: np.ndarray,
    parallel: bool | None = None,
) -> None:
    """Advance a batch of aircraft by one control step, from ``(x, u, z)`` into the outputs.

    An output may be the same array as its input (the single env steps in place); the vector
    env writes into fresh arrays, which its info then hands out without copying them.

    Parameters
    ----------
    x : array (n, 4)
        True state at ``t``.
    u : array (n, 2)
        Applied input of the previous step, deg (zeros after a reset): the reward's rate term.
    z : array (n, 4)
        Measurement at ``t``, kept where the step diverged.
    actions : array (n, 2)
        Validated normalised actions (see :func:`check_actions`); clipped to [-1, 1] here.
    limits : array (2,)
        Deflection of a unit action, deg.
    dt : float
        Control step, s.
    theta : array (1, 22) or (n, 22)
        Aircraft parameters.
    g_sign : float
        Sign of g.
    chol : array (4, 4)
        Lower Cholesky factor of the noise covariance R (zeros for no noise).
    std_normal : array (n, 4)
        Standard normal draws for the measurement noise at ``t + dt``.
    x_ref : array (n, 4)
        Reference at ``t`` (the cost uses the pre-step state, as Gymnasium's classic envs do).
    q_cost, r_cost, rate_cost : arrays (4,), (2,), (2,)
        Weights of the tracking cost (per rad^2), of the normalised action and of its change
        since the previous step.
    envelope : array (4,)
        Safe envelope, |x_i| <= envelope_i.
    x_out, u_out, z_out, reward_out, status_out
        Outputs: state at ``t + dt`` (the last finite state where the step diverged), applied
        input (deg), measurement, reward, status (``STATUS_*``).
    parallel : bool, optional
        Split the rows over numba's threads; default: from :data:`PARALLEL_MIN_ROWS` rows on (see
        :class:`KernelChooser`). The numbers are the same either way.
    """
    if parallel is None:
        parallel = x.shape[0] >= PARALLEL_MIN_ROWS
    n_threads = numba.get_num_threads() if parallel else 1
    arrays = (x, u, z, actions, limits, dt, theta, g_sign, chol, std_normal, x_ref, q_cost, r_cost, rate_cost, envelope,
              x_out, u_out, z_out, reward_out, status_out)  # fmt: skip
    if n_threads > 1:
        _batch_step_parallel(*arrays, n_threads)
    else:
        _batch_step(*arrays)


class KernelChooser:
    """Chooses, call by call, between the serial and the parallel step by their measured time
    (the vector env times its whole step, which the threads' spinning slows too).

    On idle cores the parallel step of a few thousand aircraft is about 1.8x faster (2 cores);
    but its threads wait for each other at the end of every step, so one core busy with another
    process makes it many times slower than the serial step (measured on 2 shared cores: 7 ms
    against 0.27 ms at 1024 aircraft). The rows are independent, so both give the same numbers
    and the choice only affects speed. Each kernel first runs ``burst`` calls; then the one with
    the lower running mean time per call runs, and every ``probe_every`` calls the other one runs
    ``burst`` calls (its time is that of the last of them: threads awake, the load now).

    Parameters
    ----------
    probe_every : int
        Calls between two tries of the kernel not currently chosen.
    burst : int
        Calls per try.

    Attributes
    ----------
    seconds : dict
        ``{False: serial, True: parallel}`` time per call, as measured so far.
    picks : dict
        ``{False: ..., True: ...}``: how many calls each kernel was chosen for (every call of
        :meth:`choose`, a batch under :data:`PARALLEL_MIN_ROWS` counting as serial).

    Examples
    --------
    >>> chooser = KernelChooser(probe_every=100, burst=2)
    >>> chooser.choose(16)  # below PARALLEL_MIN_ROWS: always serial
    False
    >>> picks = []
    >>> for _ in range(6):
    ...     parallel = chooser.choose(1024)
    ...     chooser.record(parallel, 1e-4 if parallel else 3e-4)
    ...     picks.append(parallel)
    >>> picks  # each tried twice, then the faster one
    [False, False, True, True, True, True]
    """

    def __init__(self, probe_every: int = 200, burst: int = 3) -> None:
        self.probe_every = int(probe_every)
        self.burst = int(burst)
        self.seconds = {False: 0.0, True: 0.0}  # time per call of each kernel
        self.calls = 0
        self.picks = {False: 0, True: 0}  # calls given to each kernel
        self._probing = False

    def choose(self, n_rows: int) -> bool:
        """Whether the next step of ``n_rows`` aircraft runs in parallel.

        Parameters
        ----------
        n_rows : int
            Batch size.

        Returns
        -------
        bool
            True for the parallel kernel.
        """
        if n_rows < PARALLEL_MIN_ROWS:
            self.picks[False] += 1
            return False
        phase = self.calls % self.probe_every
        self.calls += 1
        if self.calls <= 2 * self.burst:  # the start: a burst of each
            self._probing = True
            parallel = self.calls > self.burst
        else:
            faster = self.seconds[True] <= self.seconds[False]
            self._probing = phase < self.burst
            parallel = (not faster) if self._probing else faster
        self.picks[parallel] += 1
        return parallel

    def record(self, parallel: bool, seconds: float) -> None:
        """Fold the measured time of one call into that kernel's time.

        Parameters
        ----------
        parallel : bool
            Which kernel ran.
        seconds : float
            Its wall time.
        """
        old = self.seconds[parallel]
        self.seconds[parallel] = seconds if self._probing or old == 0.0 else 0.7 * old + 0.3 * seconds


def termination_reason(status: int, x: np.ndarray, envelope: np.ndarray, names: tuple[str, ...] = STATE_NAMES) -> str:
    """Human-readable reason for a non-OK ``status`` of one aircraft.

    Parameters
    ----------
    status : int
        ``STATUS_ENVELOPE`` or ``STATUS_DIVERGED``.
    x : array (4,)
        The aircraft's state.
    envelope : array (4,)
        The safe envelope.
    names : tuple of str
        State names.
    """
    return termination_reasons(np.array([status]), np.reshape(x, (1, -1)), envelope, names)[0]


def termination_reasons(status: np.ndarray, x: np.ndarray, envelope: np.ndarray, names: tuple[str, ...] = STATE_NAMES) -> list[str]:
    """:func:`termination_reason` of several aircraft, through their :func:`termination_codes`.

    Parameters
    ----------
    status : int array (k,)
        ``STATUS_ENVELOPE`` or ``STATUS_DIVERGED`` of each aircraft.
    x : array (k, 4)
        Their states.
    envelope : array (4,)
        The safe envelope.
    names : tuple of str
        State names.

    Returns
    -------
    list of str
        One reason per aircraft.
    """
    return termination_texts(envelope, names)[termination_codes(status, x, envelope)].tolist()
