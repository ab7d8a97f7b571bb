# Phase II hyperparameters of the flat-prior baseline: FlatPriorSAC (SAC on the 9-D joint actions of
# the raw kitchen env) regularised towards a single-step action prior p(a | s) learned from the
# play data (`sb3_helios.baselines.pretrain_flat_prior`, artifact flat_prior.pt).
# RL Zoo format: one entry per env id. `helios-sb3 train --algo flat_prior --prior flat_prior.pt`.
# Units: the agent acts every env step, so n_timesteps and learning_starts are env steps and
# agent steps alike; buffer_size, batch_size, train_freq, gradient_steps are SB3's.
# policy_kwargs: RL Zoo's Python string (nn = torch.nn) or a YAML mapping. The actor is a copy of
# the prior network (128 x 6, BatchNorm + LeakyReLU(0.2)); net_arch sets the critic only.
FrankaKitchen-v1: &kitchen
  n_timesteps: !!float 1.5e6
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4     # Adam, actor, critic and temperature
  buffer_size: 1000000
  batch_size: 256
  learning_starts: 50000          # env steps of warm-up actions sampled from the prior
  gamma: 0.99                     # per env step = per transition (one action is one env step)
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto_1.0'            # alpha_0 = 1, tuned towards target_divergence
  # delta: KL(pi || prior) in nats PER ENV STEP, summed over the 9 action dims. 1.0 is SPIRL's
  # flat-prior value (its ActionPriorSACAgent td = 1, KL summed over dims). The skill methods
  # allow 5 nats per skill of L = 10 steps; a flat agent pays its KL at every step, so 1 nat/step
  # is ~10 nats over the same 10 steps: twice the skill budget, and ~0.1 nat per action dim.
  target_divergence: 1.0
  kl_estimator: 'mc'              # the reference default (analytic_KL False): 10-sample Monte-Carlo
  n_kl_samples: 10
  prior_warmup: true
  policy_kwargs: "dict(net_arch=dict(qf=[256, 256, 256, 256, 256, 256]))"  # critic 256 x 6, LeakyReLU(0.2)
# PointMaze_Large-v3 (the far-corner target, 800-step episodes, sparse reward): the kitchen's
# settings, untuned, with a 500 k env-step budget.
PointMaze_Large-v3:
  <<: *kitchen
  n_timesteps: !!float 5e5
