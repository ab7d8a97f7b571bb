# PointMaze_Large-v3 (4-D state, 2-D actions); otherwise flat_prior.yml.
# Phase I of the flat-prior baseline: a single-step action prior p(a | s), a diagonal Gaussian over
# the pre-tanh action u = atanh(a) from an MLP on the state (the skill prior's network), fit by
# maximum likelihood to every (s, a) pair of the play data. Artifact: OUT/flat_prior.pt, read by
# `helios-sb3 train --algo flat_prior --prior OUT/flat_prior.pt` (sb3_helios.baselines).
# Usage: helios-sb3 pretrain --dataset helios/pointmaze-large-v0 --out runs/maze_flat --config pointmaze_flat_prior
# Not a skill model: there is no encoder, decoder, latent space, skill horizon or DPM, so only the
# data and optim sections and the four net keys below are read.

kind: flat_action_prior   # dispatches `helios-sb3 pretrain` to sb3_helios.baselines.pretrain_flat_prior

data:
  obs_key: observation    # the 4-D state of PointMaze's dict observation (x, y, vx, vy)
  obs_dim: 4              # refuse data of another size (null: take the dataset's)
  action_dim: 2
  val_fraction: 0.01      # 99 % / 1 % split by episode (>= 1 validation episode)
  split_seed: 0
  normalize_obs: true     # deviation: the reference does not normalise states

net:
  hidden_size: 128        # the skill prior's MLP: 128 wide ...
  prior_layers: 6         # ... 6 hidden layers ...
  batch_norm: true        # ... BatchNorm + LeakyReLU(0.2)
  log_std_bounds: [-10.0, 2.0]

optim:
  lr: 1.0e-3              # RAdam
  batch_size: 128
  epochs: 100
  steps_per_epoch: null   # null: train steps // batch_size (one pass over the data's steps)
  weight_decay: 0.0
  grad_clip_norm: null
