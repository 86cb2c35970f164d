# PPO only: the same trainer with no intrinsic reward (K = 0 in Fig. 3c-d).
defaults:
  - amf
  - _self_
name: ppo
