# @package _global_
# The paper's sizes: PPO batch 2048 per iteration (16 envs x 128 steps), everything else as App. D.
num_envs: 16
unroll_length: 128
