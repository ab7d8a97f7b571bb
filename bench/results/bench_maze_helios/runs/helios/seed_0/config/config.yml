batch_size: 256
buffer_size: 1000000
ent_coef: auto_0.01
gamma: 0.998995
gradient_steps: 1
kl_estimator: mc
latent_bound: 2.0
learning_rate: 0.0003
learning_starts: 50000
n_kl_samples: 10
n_timesteps: 500000
policy: MlpPolicy
policy_kwargs: dict(net_arch=dict(qf=[256, 256, 256, 256, 256, 256]))
target_divergence: 5.0
tau: 0.005
train_freq: 1
