data:
  obs_key: observation
  obs_dim: 4
  action_dim: 2
  val_fraction: 0.01
  split_seed: 0
  normalize_obs: true
  val_windows: 2048
net:
  latent_dim: 10
  horizon: 10
  hidden_size: 128
  encoder_cell: gru
  encoder_uses_states: true
  decoder_layers: 5
  prior_layers: 6
  batch_norm: true
  squash_actions: true
  log_std_bounds:
  - -10.0
  - 2.0
  obs_features: null
optim:
  lr: 0.001
  batch_size: 128
  epochs: 100
  steps_per_epoch: 1500
  epoch_cycles: null
  weight_decay: 0.0
  grad_clip_norm: null
loss:
  rec_loss: nll
  rec_weight: 1.0
  kl_weight: 0.0005
  prior_weight: 1.0
  dpm_kl_reduction: sum
  normal_kl_reduction: mean
  prior_kl_reduction: mean
dpm:
  enabled: false
  gamma0: 5.0
  sF: 0.1
  sF_later: 0.01
  n_laps: 2
  min_birth_atoms: 800
  component_margin: 0.1
  merge_margin: 0.0
  refit_schedule: reference
  refit_dense_epochs: 19
  refit_every: 6
  refit_epochs: null
  samples: training
  windows_per_epoch: null
  extra_kwargs: {}
plots:
  enabled: true
  tsne_samples: 2000
