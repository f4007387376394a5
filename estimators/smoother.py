"""Offline Rauch-Tung-Striebel (RTS) smoothing of an extended Kalman filter run.

Contents
--------
- :func:`rts_smooth` -- the backward pass over stored filter quantities (batched).
- :func:`ekf_rts_smooth` -- run a :class:`~estimators.kalman.BatchEKF` over a record, then smooth.

With the true model it is the accuracy floor of the tables: it uses the measurements after
``t_k`` as well as before, which no causal estimator can.

The backward pass (Simon, eqs. (9.103)-(9.105); the extended form uses the filter's own prior
``x_{k+1}^- = f(x_k^+)`` and Jacobian ``F_{k+1}``)::

    C_k   = P_k^+ F_{k+1}^T (P_{k+1}^-)^{-1}                                   (1)
    x_k^s = x_k^+ + C_k (x_{k+1}^s - x_{k+1}^-)                                (2)
    P_k^s = P_k^+ + C_k (P_{k+1}^s - P_{k+1}^-) C_k^T                          (3)

References
----------
.. [1] H. E. Rauch, F. Tung, C. T. Striebel, "Maximum likelihood estimates of linear dynamic
       systems", AIAA Journal 3(8), 1965.
.. [2] D. Simon, "Optimal State Estimation", Wiley 2006, §9.4.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from estimators.kalman import BatchEKF

__all__ = ["rts_smooth", "ekf_rts_smooth"]

Array = npt.NDArray[np.float64]


def rts_smooth(x_post: Array, P_post: Array, x_prior: Array, P_prior: Array, F: Array) -> tuple[Array, Array]:
    """RTS backward pass, eqs. (1)-(3) of the module docstring.

    Parameters
    ----------
    x_post : ndarray of shape (n_steps, n_batch, d)
        Filtered means ``x_k^+``.
    P_post : ndarray of shape (n_steps, n_batch, d, d)
        Their covariances.
    x_prior, P_prior : ndarrays of the same shapes
        Predictions ``x_k^-``, ``P_k^-`` into step k (entry 0 is not used).
    F : ndarray of shape (n_steps, n_batch, d, d)
        ``F[k] = d x_k / d x_{k-1}``, the Jacobian of the prediction into step k (entry 0 unused).

    Returns
    -------
    x_smooth : ndarray of shape (n_steps, n_batch, d)
    P_smooth : ndarray of shape (n_steps, n_batch, d, d)

    Raises
    ------
    ValueError
        If the shapes do not match.
    """
    x_post, P_post = np.asarray(x_post, dtype=np.float64), np.asarray(P_post, dtype=np.float64)
    x_prior, P_prior = np.asarray(x_prior, dtype=np.float64), np.asarray(P_prior, dtype=np.float64)
    F = np.asarray(F, dtype=np.float64)
    if x_post.ndim != 3:
        raise ValueError(f"`x_post` must have shape (n_steps, n_batch, d), got {x_post.shape}")
    T, n, d = x_post.shape
    for name, arr, shape in (
        ("P_post", P_post, (T, n, d, d)), ("x_prior", x_prior, (T, n, d)),
        ("P_prior", P_prior, (T, n, d, d)), ("F", F, (T, n, d, d)),
    ):  # fmt: skip
        if arr.shape != shape:
            raise ValueError(f"`{name}` must have shape {shape}, got {arr.shape}")
    xs, Ps = x_post.copy(), P_post.copy()
    for k in range(T - 2, -1, -1):
        # C = P^+ F^T (P^-)^-1, via a solve with the symmetric P^-: C^T = (P^-)^-1 F P^+
        C = np.swapaxes(np.linalg.solve(P_prior[k + 1], F[k + 1] @ P_post[k]), -1, -2)  # (1)
        xs[k] = x_post[k] + (C @ (xs[k + 1] - x_prior[k + 1])[..., None])[..., 0]  # (2)
        Pk = P_post[k] + C @ (Ps[k + 1] - P_prior[k + 1]) @ np.swapaxes(C, -1, -2)  # (3)
        Ps[k] = 0.5 * (Pk + np.swapaxes(Pk, -1, -2))
    return xs, Ps


def ekf_rts_smooth(ekf: BatchEKF, z: npt.ArrayLike, u: npt.ArrayLike | None = None) -> tuple[Array, Array]:
    """Filter a record with ``ekf`` (update with ``z[0]``, then predict/update) and smooth it.

    Parameters
    ----------
    ekf : BatchEKF
        A freshly reset filter (its ``x``, ``P`` are the prior at step 0); it is advanced.
    z : array_like of shape (n_steps, n_batch, dim_z)
        Measurements ``z_0 .. z_{T-1}``.
    u : array_like of shape (n_steps - 1, n_batch, dim_u), optional
        Inputs ``u_0 .. u_{T-2}`` (``u_k`` is held from step k to k + 1).

    Returns
    -------
    x_smooth : ndarray of shape (n_steps, n_batch, dim_x)
    P_smooth : ndarray of shape (n_steps, n_batch, dim_x, dim_x)
    """
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 3 or z.shape[1:] != (ekf.n_batch, ekf.dim_z):
        raise ValueError(f"`z` must have shape (n_steps, {ekf.n_batch}, {ekf.dim_z}), got {z.shape}")
    T = z.shape[0]
    u = np.zeros((T - 1, ekf.n_batch, 0)) if u is None else np.asarray(u, dtype=np.float64)
    if u.shape != (T - 1, ekf.n_batch, ekf.dim_u):
        raise ValueError(f"`u` must have shape ({T - 1}, {ekf.n_batch}, {ekf.dim_u}), got {u.shape}")
    n, d = ekf.n_batch, ekf.dim_x
    x_post, P_post = np.empty((T, n, d)), np.empty((T, n, d, d))
    x_prior, P_prior, F = np.empty((T, n, d)), np.empty((T, n, d, d)), np.empty((T, n, d, d))
    x_prior[0], P_prior[0], F[0] = ekf.x, ekf.P, np.eye(d)
    for k in range(T):
        if k:
            ekf.predict(u[k - 1])
            x_prior[k], P_prior[k], F[k] = ekf.x_prior, ekf.P_prior, ekf.F
        ekf.update(z[k])
        x_post[k], P_post[k] = ekf.x_post, ekf.P_post
    return rts_smooth(x_post, P_post, x_prior, P_prior, F)
