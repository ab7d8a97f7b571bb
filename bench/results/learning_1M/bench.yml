dataset: helios/kitchen-scripted-v1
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
  max_episode_steps: 450
eval_freq: 25000
eval_episodes: 10
hyperparams:
  helios: {}
  spirl: {}
pretrain_epochs: 12
pretrain_overrides: {}
priors: {}
n_timesteps: 1000000
methods:
- helios
- spirl
seeds:
- 0
- 1
- 2
