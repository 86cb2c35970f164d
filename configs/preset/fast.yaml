# @package _global_
# For accelerators: thousands of environments per iteration, the learning scaled to keep up.
# Differs from `paper` (2048 env steps per iteration, 320 PPO and 320 meta minibatch steps,
# 128 trust-region steps per model): 2048 envs x 16 steps = 32,768 env steps per iteration;
# PPO 4 epochs x 8 minibatches of 4096 (32 steps, and 32 α meta-steps); models 2 epochs x 8
# minibatches of 2048 from batches of 16,384 (16 trust-region steps each); warm-up of
# 3 x 32,768 ≈ the paper's 40 x 2048 transitions. Fewer, larger updates per env step than the
# paper: compare learning curves against `paper` before relying on it.
num_envs: 2048
unroll_length: 16
warmup_batches: 3
log_every: 5
ppo:
  epochs: 4
  minibatch_size: 4096
method:
  model:
    batch_size: 16384
    minibatch_size: 2048
    epochs: 2
