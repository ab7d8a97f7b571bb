dataset: helios/kitchen-play7-v2
tasks:
- microwave
- kettle
- bottom burner
- light switch
- slide cabinet
- hinge cabinet
- top burner
eval_tasks:
- microwave
- kettle
- bottom burner
- light switch
- slide cabinet
- hinge cabinet
- top burner
env_kwargs:
  max_episode_steps: 280
eval_freq: 25000
eval_episodes: 10
hyperparams:
  helios: {}
pretrain_epochs: null
pretrain_overrides: {}
priors:
  helios: ../zero_shot_reach/play7_prior/skill_model.pt
n_timesteps: 300000
methods:
- helios
seeds:
- 0
