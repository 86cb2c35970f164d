# @package _global_
# Tiny sizes so a whole run (compile included) finishes in a few minutes on a 2-core CPU.
total_steps: 1024
num_envs: 4
unroll_length: 32
replay_capacity: 20000
warmup_batches: 2
log_every: 2
env:
  episode_length: 200
ppo:
  epochs: 2
  minibatch_size: 32
method:
  model:
    batch_size: 256
    minibatch_size: 64
    epochs: 1
