# Phase II hyperparameters of the BC + fine-tune baseline: an SB3 SAC actor cloned from the play
# data (maximum likelihood of its tanh-Gaussian on every (s, a) pair), then ordinary SAC on the
# raw kitchen env (fresh critics; BCSAC only draws its warm-up actions from the cloned policy).
# RL Zoo format: one entry per env id. `helios-sb3 train --algo bc --dataset <minari id or dir>`.
# Units: n_timesteps and learning_starts count env steps (= agent steps for a flat agent).
# bc_* keys configure the cloning (`sb3_helios.baselines.make_bc_model`); the rest are SAC's.
# policy_kwargs: RL Zoo's Python string (nn = torch.nn) or a YAML mapping.
FrankaKitchen-v1: &kitchen
  n_timesteps: !!float 1.5e6
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 1000000
  batch_size: 256
  # Same env-step warm-up as the other methods, acting with the cloned policy (as the reference's
  # prior-initialised policy does), so the fresh critics first see what the BC policy achieves.
  learning_starts: 50000
  policy_warmup: true
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto_1.0'            # alpha_0 = 1, tuned towards SB3's target entropy -dim(A)
  # The same networks as the flat SAC baseline (zoo_configs/sac.yml), so BC differs from it by
  # the pretrained actor only.
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256, 256, 256, 256, 256], qf=[256, 256, 256, 256, 256, 256]), activation_fn=nn.LeakyReLU)"
  bc_epochs: 100                  # passes over the (s, a) pairs (the Phase I prior trains 100 epochs)
  bc_batch_size: 256
  bc_learning_rate: !!float 1e-3  # RAdam, as Phase I
  bc_loss: 'nll'                  # maximum likelihood ('mse': squared error of the deterministic action)
# PointMaze_Large-v3 (the far-corner target, 800-step episodes, sparse reward): the kitchen's
# settings, untuned, with a 500 k env-step budget.
PointMaze_Large-v3:
  <<: *kitchen
  n_timesteps: !!float 5e5
