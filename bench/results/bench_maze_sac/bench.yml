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
  sac:
    train_freq: 10
pretrain_epochs: null
pretrain_overrides: {}
priors: {}
n_timesteps: 500000
methods:
- sac
seeds:
- 0
- 1
- 2
