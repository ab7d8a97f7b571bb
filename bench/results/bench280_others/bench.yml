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
  sac:
    train_freq: 10
  bc:
    train_freq: 10
  flat_prior:
    train_freq: 10
  ssp: {}
pretrain_epochs: null
pretrain_overrides: {}
priors:
  spirl: ../prior_spirl_e100/skill_model.pt
  flat_prior: ./priors/flat_prior/flat_prior.pt
n_timesteps: 500000
methods:
- sac
- bc
- flat_prior
- ssp
seeds:
- 0
