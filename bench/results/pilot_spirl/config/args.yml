agent_timesteps: 40000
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
eval_episodes: 5
eval_freq: 25000
log_folder: runs/pilot_spirl/logs
n_timesteps: 400000
prior: /work/main/runs/prior_spirl/skill_model.pt
save_freq: 50000
save_replay_buffer: false
seed: 0
skill_horizon: 10
trained_agent: null
