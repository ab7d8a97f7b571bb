# rl_zoo3 hyperparameters of helios on the skill-level kitchen (sb3_helios.zoo), keyed by its env id:
#   HELIOS_PRIOR=runs/prior/skill_model.pt python -m sb3_helios.zoo train --algo helios --env HeliosKitchenSkill-v0
# Units are rl_zoo3's: n_timesteps and learning_starts count SKILLS (agent steps), here for L = 10
# (1.5e6 env steps = 150k skills; 50k env steps of warm-up = 5k skills); the values otherwise
# follow zoo_configs/helios.yml (the helios-sb3 train config, in env steps). The env's settings
# (prior, episode_steps 280, latent_bound 2.0, tasks) are sb3_helios.zoo.make_skill_env's defaults;
# set them with --env-kwargs (kept in the run's args.yml, which rl_zoo3's enjoy reads).
HeliosKitchenSkill-v0: &kitchen
  n_timesteps: 150000
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 1000000
  batch_size: 256
  learning_starts: 5000           # skills of warm-up sampled from the prior
  gamma: 0.998995                 # per ENV step: 0.99 per 10-step skill
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto_0.01'
  target_divergence: 5.0
  kl_estimator: 'mc'
  n_kl_samples: 10
  regularization: 'prior'
  policy_kwargs: "dict(net_arch=dict(qf=[256, 256, 256, 256, 256, 256]))"
# PointMaze_Large-v3's skill level (800-step episodes): the same settings, 50k skills (500k env steps).
HeliosPointMazeSkill-v0:
  <<: *kitchen
  n_timesteps: 50000
