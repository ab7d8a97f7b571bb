agent_timesteps: 30000
algo: spirl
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
n_timesteps: 300000
prior: ../../../../../spirl280_300k/priors/spirl/skill_model.pt
save_freq: 100000
save_replay_buffer: true
seed: 1
skill_horizon: 10
trained_agent: null
