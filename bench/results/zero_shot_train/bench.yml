dataset: helios/kitchen-scripted-v1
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
  max_episode_steps: 800
eval_freq: 25000
eval_episodes: 10
hyperparams:
  helios: {}
  spirl: {}
pretrain_epochs: null
pretrain_overrides: {}
priors:
  helios: /work/main/bench/results/learning/priors/helios/skill_model.pt
  spirl: /work/main/bench/results/learning/priors/spirl/skill_model.pt
n_timesteps: 500000
methods:
- helios
- spirl
seeds:
- 0
