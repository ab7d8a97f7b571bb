# Phase II hyperparameters of SSP (skill-space policy without a prior): HeliosSAC with plain
# entropy regularisation in the latent space (regularization='entropy' is set by --algo ssp).
# The prior file is still needed for its decoder (and L); its prior network is not used: the
# actor starts from scratch and warm-up skills are uniform in the latent box.
# RL Zoo format: one entry per env id. `helios-sb3 train --algo ssp --prior skill_model.pt`.
# Units: n_timesteps and learning_starts count ENV steps (divided by the skill horizon L);
# buffer_size, batch_size, train_freq and gradient_steps count skill transitions (SB3's units).
FrankaKitchen-v1: &kitchen
  n_timesteps: !!float 1.5e6
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 1000000
  batch_size: 256
  learning_starts: 50000          # env steps of uniform warm-up skills
  gamma: 0.998995                 # per env step: 0.99 per skill of L = 10 (see helios.yml)
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto_1.0'            # alpha_0 = 1, tuned towards SAC's target entropy -dim(z)
  target_entropy: 'auto'
  latent_bound: 2.0
  policy_kwargs: "dict(net_arch=dict(qf=[256, 256, 256, 256, 256, 256]))"  # critic 256 x 6, LeakyReLU(0.2)
# PointMaze_Large-v3 (the far-corner target, 800-step episodes, sparse reward): the kitchen's
# settings, untuned, with a 500 k env-step budget.
PointMaze_Large-v3:
  <<: *kitchen
  n_timesteps: !!float 5e5
