# Phase II hyperparameters of SPIRL: the same HeliosSAC pipeline, with a prior pretrained WITHOUT the
# DPM term (a single-Gaussian skill prior; `helios-sb3 pretrain` with the spirl config).
# RL Zoo format: one entry per env id. `helios-sb3 train --algo spirl --prior spirl_skill_model.pt`.
# Units: n_timesteps and learning_starts count ENV steps; the trainer divides them by the skill
# horizon L of the prior (10 for the reference: 1.5e6 env steps = 150k skills, 50k = 5k skills).
# buffer_size, batch_size, train_freq and gradient_steps count skill transitions (SB3's units).
# policy_kwargs: RL Zoo's Python string (nn = torch.nn) or a YAML mapping. The actor is a copy of
# the prior network (its architecture cannot be set); net_arch sets the critic.
FrankaKitchen-v1: &kitchen
  n_timesteps: !!float 1.5e6
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4     # Adam, actor, critic and temperature
  buffer_size: 1000000
  batch_size: 256
  learning_starts: 50000          # env steps of warm-up skills sampled from the prior
  # HeliosSAC discounts per ENV step (a skill of k steps gets gamma**k); the reference discounts
  # 0.99 per skill, i.e. 0.99 ** (1 / 10) per env step for L = 10.
  gamma: 0.998995
  tau: 0.005
  train_freq: 1                   # one gradient step per skill
  gradient_steps: 1
  ent_coef: 'auto_0.01'           # alpha_0 = 0.01 (reference 1: see docs/design.md), tuned towards target_divergence
  target_divergence: 5.0          # delta: KL(pi || prior) in nats, summed over latent dims
  kl_estimator: 'mc'              # the SPIRL reference default (analytic_KL: False): 10-sample Monte-Carlo,
  n_kl_samples: 10                # as HELIOS's; 'analytic' gives the closed form (same value, less noise)
  latent_bound: 2.0               # the latent action box [-2, 2]
  policy_kwargs: "dict(net_arch=dict(qf=[256, 256, 256, 256, 256, 256]))"  # critic 256 x 6, LeakyReLU(0.2)
# PointMaze_Large-v3 (the far-corner target, 800-step episodes, sparse reward): the kitchen's
# settings, untuned, with a 500 k env-step budget.
PointMaze_Large-v3:
  <<: *kitchen
  n_timesteps: !!float 5e5
