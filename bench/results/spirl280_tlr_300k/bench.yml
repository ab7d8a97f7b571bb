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
    ent_coef: auto_1.0
    temperature_lr: 0.003
pretrain_epochs: null
pretrain_overrides: {}
priors:
  spirl: ../spirl280_300k/priors/spirl/skill_model.pt
n_timesteps: 300000
methods:
- spirl
seeds:
- 0
