env_id: FrankaKitchen-v1
dataset: helios/kitchen-mixed-v0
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
  spirl: {}
pretrain_epochs: null
pretrain_overrides: {}
priors:
  spirl: ../prior_mixed_spirl/skill_model.pt
n_timesteps: 500000
methods:
- spirl
seeds:
- 0
- 1
- 2
- 3
- 4
