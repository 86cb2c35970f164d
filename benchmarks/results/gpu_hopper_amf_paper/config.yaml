seed: 0
total_steps: 204800
num_envs: 16
unroll_length: 128
run_dir: /root/out/hopper_amf_paper
replay_capacity: 1100000
warmup_batches: 40
log_every: 10
env:
  name: hopper
  delay: 40
  episode_length: 1000
  solver_iterations: 1
  ls_iterations: 4
  beta: 0.02
  alpha_lr: 0.01
  budget: 3000000
ppo:
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.2
  value_coef: 0.5
  ent_coef: 0.0
  policy_lr: 0.0003
  ext_value_lr: 0.0001
  epochs: 10
  minibatch_size: 64
  max_grad_norm: 0.5
  hidden:
  - 64
  - 64
method:
  name: amf
  num_models: 2
  fusion: alpha
  alpha_init: 0.0
  meta_inner: adam
  model_target: next
  model:
    num_models: 2
    hidden:
    - 64
    - 64
    kappa: 0.001
    c_reg: 0.01
    cg_iters: 10
    cg_damping: 0.01
    backtrack_iters: 10
    backtrack_ratio: 0.5
    accept_ratio: 1.5
    batch_size: 2048
    minibatch_size: 64
    epochs: 4
    optimizer: trust_region
    adam_lr: 0.001
