# Phase II hyperparameters of the flat SAC baseline (SB3 SAC on 9-D joint actions), RL Zoo
# format: one entry per env id. `helios-sb3 train --algo sac` reads it.
# Units: n_timesteps and learning_starts count ENV steps (the flat agent acts every env step,
# so they equal agent steps here); buffer_size, batch_size, train_freq, gradient_steps are SB3's.
# policy_kwargs: RL Zoo's Python string (nn = torch.nn) or a YAML mapping.
FrankaKitchen-v1: &kitchen
  n_timesteps: !!float 1.5e6
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 1000000
  batch_size: 256
  # Same env-step warm-up as the skill methods (~50k env steps of uniform actions).
  learning_starts: 50000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto_1.0'         # alpha_0 = 1, tuned towards SB3's target entropy -dim(A)
  # Same critic as the skill methods (256 x 6, LeakyReLU); the actor uses the same MLP.
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256, 256, 256, 256, 256], qf=[256, 256, 256, 256, 256, 256]), activation_fn=nn.LeakyReLU)"
# PointMaze_Large-v3 (the far-corner target, 800-step episodes, sparse reward): the kitchen's
# settings, untuned, with a 500 k env-step budget.
PointMaze_Large-v3:
  <<: *kitchen
  n_timesteps: !!float 5e5
