agent_timesteps: 30000
algo: helios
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
  - slide cabinet
  - hinge cabinet
  - top burner
eval_episodes: 10
eval_freq: -1
log_folder: ..
n_timesteps: 300000
prior: ../../../../../zero_shot_reach/play7_prior/skill_model.pt
save_freq: 100000
save_replay_buffer: true
seed: 0
skill_horizon: 10
trained_agent: null
