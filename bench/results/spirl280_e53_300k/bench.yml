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
  spirl: {}
pretrain_epochs: null
pretrain_overrides: {}
priors:
  spirl: ./prior/skill_model.pt
n_timesteps: 300000
methods:
- spirl
seeds:
- 0
