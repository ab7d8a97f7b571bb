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
pretrain_epochs: 12
pretrain_overrides: {}
priors: {}
n_timesteps: 625000
methods:
- helios
seeds:
- 1
- 2
