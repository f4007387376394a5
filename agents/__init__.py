"""Agents for F16Lateral: the seed's LQR and RL training on observation sources.

Contents
--------
- :mod:`agents.lqr` -- :class:`~agents.lqr.LQRPolicy`, the seed's gain or one designed from a model;
  :class:`~agents.lqr.AdaptiveLQRPolicy`, the design re-done from ``theta_hat``; the named fixed
  controllers :data:`~agents.lqr.CONTROLLERS`.
- :mod:`agents.residual` -- :class:`~agents.residual.ResidualAction`, residual policy learning on a
  fixed controller (an rl-zoo3 ``env_wrapper``).
- :mod:`agents.sources` -- observation sources (``raw``, ``stack``, ``cloe``, ``oracle``, ...),
  each registered as ``F16Lateral-<source>-v0``.
- :mod:`agents.metrics` -- tracking metrics (``roll_rmse_settled``, ``surface_rate_rms_deg``, ...).
- :mod:`agents.evaluation` -- batched held-out evaluation flights of any policy.
- :mod:`agents.training` -- resumable SB3 / sb3-contrib training from rl-zoo3 YAML files.
- :mod:`agents.cli` -- ``f16-cloe train`` and ``f16-cloe evaluate``.
- :mod:`agents.sb3` -- the small train/evaluate API for a wrapper class of your own.
- :mod:`agents.sb3_vec_env` -- :class:`~agents.sb3_vec_env.SB3VecEnv`, a Gymnasium vector env
  (the native one, or a vector estimator wrapper) as an SB3 ``VecEnv``.

Nothing here is imported eagerly: ``import agents.sources`` registers the source ids, and the
training modules need the ``rl`` extra.
"""
