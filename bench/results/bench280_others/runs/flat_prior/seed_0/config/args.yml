agent_timesteps: 500000
algo: flat_prior
config_file: null
dataset: null
device: auto
env: FrankaKitchen-v1
env_kwargs:
  max_episode_steps: 280
  tasks:
  - microwave
  - kettle
  - bottom burner
  - light switch
eval_episodes: 10
eval_freq: -1
log_folder: ..
n_timesteps: 500000
prior: ../../../../priors/flat_prior/flat_prior.pt
save_freq: 100000
save_replay_buffer: true
seed: 0
skill_horizon: 1
trained_agent: null
