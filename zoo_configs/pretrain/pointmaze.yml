# Phase I pretraining for PointMaze_Large-v3: the HELIOS skill model with a DP-mixture prior.
# The kitchen recipe (kitchen.yml) on the maze's 4-D state (x, y, vx, vy) and 2-D actions; an epoch is
# 1,500 gradient steps (about the kitchen data's 1,404), so 100 epochs cost what the kitchen's do.
# Usage: helios-sb3 pretrain --dataset helios/pointmaze-large-v0 --out runs/maze_skills --config pointmaze

data:
  obs_key: observation    # the 4-D state of PointMaze's dict observation (x, y, vx, vy)
  obs_dim: 4              # refuse data of another size (null: take the dataset's)
  action_dim: 2
  val_fraction: 0.01      # 99 % / 1 % split by episode (>= 1 validation episode)
  split_seed: 0
  normalize_obs: true     # deviation: the reference does not normalise states
  val_windows: 2048

net:
  latent_dim: 10          # nz
  horizon: 10             # L actions per skill (windows of L + 1 states)
  hidden_size: 128
  encoder_cell: gru       # the paper's GRU (the stored reference code has an LSTM)
  encoder_uses_states: true   # concat(a_t, s_t) per encoder step, as the reference
  decoder_layers: 5       # closed-loop MLP on concat(s_t, z), BatchNorm + LeakyReLU(0.2)
  prior_layers: 6         # p(z | s_0): MLP
  batch_norm: true
  squash_actions: true    # tanh in training and at run time (the reference only at run time)
  log_std_bounds: [-10.0, 2.0]
  obs_features: null      # all 4 entries: the maze state is position and velocity

optim:
  lr: 1.0e-3              # RAdam
  batch_size: 128
  epochs: 100
  steps_per_epoch: 1500   # gradient steps an epoch (null: one pass over the data's steps)
  epoch_cycles: null      # ... or this many passes of SPIRL's loader (train steps / (L + 1) windows); the reference: 50
  weight_decay: 0.0
  grad_clip_norm: null

loss:
  rec_loss: nll           # reference: NLL of a unit-variance Gaussian (0.5 x MSE + const); mse: plain MSE (halves beta)
  rec_weight: 1.0         # zeta1: weight of the reconstruction term
  kl_weight: 5.0e-4       # zeta2 = beta: KL(q || DPM), N(0, I) before the first fit
  prior_weight: 1.0       # zeta3: KL(q.detach() || p(z | s_0))
  dpm_kl_reduction: sum   # over latent dims, then mean over the batch (HELIOS)
  normal_kl_reduction: mean   # mean over batch x dims (SPIRL)
  prior_kl_reduction: mean

dpm:
  enabled: true
  gamma0: 5.0             # DP concentration
  sF: 0.1                 # prior covariance scale for the first fit ...
  sF_later: 0.01          # ... and for every warm refit after it
  n_laps: 2
  min_birth_atoms: 800
  component_margin: 0.1   # nats per datum a new component must earn (the settling rules; the mixture's own default: 0.3)
  merge_margin: 0.0       # merges and deletes only when the ELBO rises (hysteresis): 8 components on the v2 data
  refit_schedule: reference  # gap int(exp(4 e / 100)) after a refit at epoch e: 0-18, 20, 22, ..., 71, 88 (33 fits)
  refit_dense_epochs: 19  # refit_schedule: dense_then_every (the former default): epochs 0-18 ...
  refit_every: 6          # ... then every 6th epoch
  refit_epochs: null      # an explicit list of epochs overrides the schedule
  samples: training       # refit on the z ~ q the epoch's gradient steps drew (reference) ...
  windows_per_epoch: null # ... or with `samples: windows` on a fresh pass (null: every window once)
  extra_kwargs: {}        # further DirichletProcessMixture arguments

plots:
  enabled: true
  tsne_samples: 2000
