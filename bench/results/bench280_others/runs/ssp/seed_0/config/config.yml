batch_size: 256
buffer_size: 1000000
ent_coef: auto_1.0
gamma: 0.998995
gradient_steps: 1
latent_bound: 2.0
learning_rate: 0.0003
learning_starts: 50000
n_timesteps: 500000
policy: MlpPolicy
policy_kwargs: dict(net_arch=dict(qf=[256, 256, 256, 256, 256, 256]))
target_entropy: auto
tau: 0.005
train_freq: 1
