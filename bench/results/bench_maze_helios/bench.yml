env_id: PointMaze_Large-v3
dataset: helios/pointmaze-large-v0
tasks:
- success
eval_tasks:
- success
env_kwargs:
  max_episode_steps: 800
eval_freq: 25000
eval_episodes: 10
hyperparams:
  helios: {}
pretrain_epochs: null
pretrain_overrides: {}
priors:
  helios: ../prior_maze_helios/skill_model.pt
n_timesteps: 500000
methods:
- helios
seeds:
- 0
