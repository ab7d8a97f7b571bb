- epoch: 0
  date: '2026-12-22T17:47:02+00:00'
  cpu: AMD EPYC
  cpu_capability: AVX2
  cpu_count: 2
  torch_threads: 1
  cuda: null
  platform: Linux-6.18.44-fc-v5701-x86_64-with-glibc2.36
  python: 3.11.7
  versions:
    sb3_helios: 0.1.0
    stable_baselines3: 2.9.2
    torch: 2.13.0+cpu
    numpy: 2.4.6
    gymnasium: 1.4.0
    gymnasium_robotics: 1.4.2
    mujoco: 3.11.0
