# rl-zoo3 hyper-parameters of SAC on F16Lateral's observation sources (see ppo.yml).
#   python -m rl_zoo3.train --algo sac --env F16Lateral-cloe-v0 --gym-packages agents.sources \
#       -conf agents/hyperparams/sac.yml
# rl-zoo3's usual continuous-control values; 100k steps took 43-74 min a run, two runs side by side
# on 2 cores, evaluation included (BENCHMARKS.md §8c).
F16Lateral-raw-v0: &sac
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  normalize: false
  learning_rate: !!float 3e-4
  buffer_size: 100000
  learning_starts: 5000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  env_kwargs:
    max_episode_steps: 2000
F16Lateral-stack-v0: *sac
F16Lateral-lowpass-v0: *sac
F16Lateral-ekf-v0: *sac
F16Lateral-joint_ekf-v0: *sac
F16Lateral-cloe-v0: *sac
F16Lateral-cloe_notau-v0: *sac
F16Lateral-cloe_theta-v0: *sac
F16Lateral-cloe_theta_cold-v0: *sac
F16Lateral-cloe_global-v0: *sac
F16Lateral-oracle-v0: *sac
F16Lateral-oracle_theta-v0: *sac
