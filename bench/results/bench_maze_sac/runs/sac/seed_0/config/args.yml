agent_timesteps: 500000
algo: sac
config_file: null
dataset: null
device: auto
env: PointMaze_Large-v3
env_kwargs:
  max_episode_steps: 800
eval_episodes: 10
eval_freq: -1
log_folder: ..
n_timesteps: 500000
prior: null
save_freq: 100000
save_replay_buffer: true
seed: 0
skill_horizon: 1
trained_agent: null
