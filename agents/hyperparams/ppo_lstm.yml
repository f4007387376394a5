# rl-zoo3 hyper-parameters of sb3-contrib's RecurrentPPO (rl-zoo3's "ppo_lstm"), the field's
# other usual answer to noisy observations: an LSTM policy on the raw measurement.
#   python -m rl_zoo3.train --algo ppo_lstm --env F16Lateral-raw-v0 --gym-packages agents.sources \
#       -conf agents/hyperparams/ppo_lstm.yml
# The PPO values of ppo.yml; an LSTM of 64 units (sb3-contrib's default of 256 costs 4x the time).
F16Lateral-raw-v0: &ppo_lstm
  n_envs: 8
  n_timesteps: !!float 1.5e5
  policy: 'MlpLstmPolicy'
  normalize: true
  n_steps: 256
  batch_size: 128
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(lstm_hidden_size=64, net_arch=dict(pi=[64], vf=[64]))"
  env_kwargs:
    max_episode_steps: 2000
F16Lateral-stack-v0: *ppo_lstm
F16Lateral-lowpass-v0: *ppo_lstm
F16Lateral-ekf-v0: *ppo_lstm
F16Lateral-joint_ekf-v0: *ppo_lstm
F16Lateral-cloe-v0: *ppo_lstm
F16Lateral-cloe_notau-v0: *ppo_lstm
F16Lateral-cloe_theta-v0: *ppo_lstm
F16Lateral-cloe_theta_cold-v0: *ppo_lstm
F16Lateral-cloe_global-v0: *ppo_lstm
F16Lateral-oracle-v0: *ppo_lstm
F16Lateral-oracle_theta-v0: *ppo_lstm
