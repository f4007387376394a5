# rl-zoo3 hyper-parameters of PPO on F16Lateral's observation sources (one env id per source,
# registered by `agents.sources`):
#   python -m rl_zoo3.train --algo ppo --env F16Lateral-cloe-v0 --gym-packages agents.sources \
#       -conf agents/hyperparams/ppo.yml
# `f16-cloe train --algo ppo` reads the same entries. Every source uses the same values (the
# study compares sources at an equal budget); override one with --hyperparams.
# 8 envs x 256 steps per update with 128-sample minibatches (160 gradient steps per 2048 env
# steps, half the 320 of SB3's default: 64-sample minibatches over 2048-step rollouts): about twice
# the env-steps/s on one core; in pilot runs on `oracle` the return of 20 s episodes flattened
# by 50-100k steps, on `raw` by 100-150k. 150k steps per run (BENCHMARKS.md §8).
F16Lateral-raw-v0: &ppo
  n_envs: 8
  n_timesteps: !!float 1.5e5
  policy: 'MlpPolicy'
  normalize: true
  n_steps: 256
  batch_size: 128
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  ent_coef: 0.0
  clip_range: 0.2
  env_kwargs:
    max_episode_steps: 2000   # 20 s training episodes; evaluation flies 100 s
F16Lateral-stack-v0: *ppo
F16Lateral-lowpass-v0: *ppo
F16Lateral-ekf-v0: *ppo
F16Lateral-joint_ekf-v0: *ppo
F16Lateral-cloe-v0: *ppo
F16Lateral-cloe_notau-v0: *ppo
F16Lateral-cloe_theta-v0: *ppo
F16Lateral-cloe_theta_cold-v0: *ppo
F16Lateral-cloe_global-v0: *ppo
F16Lateral-oracle-v0: *ppo
F16Lateral-oracle_theta-v0: *ppo
