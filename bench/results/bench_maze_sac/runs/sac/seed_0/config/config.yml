batch_size: 256
buffer_size: 1000000
ent_coef: auto_1.0
gamma: 0.99
gradient_steps: 1
learning_rate: 0.0003
learning_starts: 50000
n_timesteps: 500000
policy: MlpPolicy
policy_kwargs: dict(net_arch=dict(pi=[256, 256, 256, 256, 256, 256], qf=[256, 256,
  256, 256, 256, 256]), activation_fn=nn.LeakyReLU)
tau: 0.005
train_freq: 10
