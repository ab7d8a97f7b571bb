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
  spirl:
    target_divergence: 15
pretrain_epochs: null
pretrain_overrides: {}
priors:
  spirl: ../spirl280_300k/priors/spirl/skill_model.pt
n_timesteps: 150000
methods:
- spirl
seeds:
- 0
