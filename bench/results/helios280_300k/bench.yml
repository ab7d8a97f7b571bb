dataset: helios/kitchen-scripted-v2
tasks:
- microwave
- kettle
- bottom burner
- light switch
eval_tasks:
- microwave
- kettle
- bottom burner
- light switch
env_kwargs:
  max_episode_steps: 280
eval_freq: 25000
eval_episodes: 10
hyperparams:
  helios: {}
pretrain_epochs: null
pretrain_overrides: {}
priors:
  helios: ../dpm_pretrain_margins/margin_0.1_hysteresis/skill_model.pt
n_timesteps: 300000
methods:
- helios
seeds:
- 0
- 1
