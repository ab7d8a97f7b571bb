# Phase I pretraining for PointMaze_Large-v3: the SPIRL skill model with one Gaussian prior (no DPM).
# The kitchen recipe (spirl.yml) on the maze's 4-D state (x, y, vx, vy) and 2-D actions; an epoch is
# 1,500 gradient steps (about the kitchen data's 1,404), so 100 epochs cost what the kitchen's do.
# Usage: helios-sb3 pretrain --dataset helios/pointmaze-large-v0 --out runs/maze_skills --config pointmaze_spirl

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
  enabled: false          # SPIRL: no mixture, KL to N(0, I)

plots:
  enabled: true
  tsne_samples: 2000
