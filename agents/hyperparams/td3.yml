# rl-zoo3 hyper-parameters of TD3 on F16Lateral's observation sources (see ppo.yml).
#   python -m rl_zoo3.train --algo td3 --env F16Lateral-cloe-v0 --gym-packages agents.sources \
#       -conf agents/hyperparams/td3.yml
F16Lateral-raw-v0: &td3
  n_envs: 1
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  normalize: false
  learning_rate: !!float 1e-3
  buffer_size: 100000
  learning_starts: 5000
  batch_size: 256
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  noise_type: 'normal'
  noise_std: 0.1
  env_kwargs:
    max_episode_steps: 2000
F16Lateral-stack-v0: *td3
F16Lateral-lowpass-v0: *td3
F16Lateral-ekf-v0: *td3
F16Lateral-joint_ekf-v0: *td3
F16Lateral-cloe-v0: *td3
F16Lateral-cloe_notau-v0: *td3
F16Lateral-cloe_theta-v0: *td3
F16Lateral-cloe_theta_cold-v0: *td3
F16Lateral-cloe_global-v0: *td3
F16Lateral-oracle-v0: *td3
F16Lateral-oracle_theta-v0: *td3
