# amf_jax main config: `python -m amf_jax.train env=ant method=amf preset=smoke seed=3 ...`
# (`python -m amf_jax.train --help` lists the choices, `--cfg job` prints the composed config).
# Group choices: env (hopper, walker2d, ant, halfcheetah, humanoid, inverted_pendulum);
# method (amf, amf_mse, amf_nn, curiosity, disagreement, hashing, infogain, module, ppo,
# surprise); preset (paper, fast, smoke). The preset is applied after this file.
defaults:
  - _self_
  - env: hopper
  - method: amf
  - preset: paper

seed: 0
num_seeds: 1                 # seeds trained side by side (vmap), seed, seed+1, ...
num_devices: 1               # data-parallel over this many local devices (envs split)
total_steps: ${env.budget}   # training env steps; the replay warm-up is extra (App. D)
num_envs: 16                 # num_envs * unroll_length = the PPO batch L (2048 in the paper)
unroll_length: 128
run_dir: runs/${env.name}_${method.name}_s${seed}
replay_capacity: 1100000     # App. D: 1.1M, FIFO (methods that read only their newest transitions keep those)
warmup_batches: 40           # App. D: B = 40 batches of the initial policy before training
log_every: 5                 # iterations per chunk (the warm-up's and the run's last may be shorter)
resume: ""                   # a run directory: continue it from its latest checkpoint
overwrite: false             # true: a fresh run may replace the run that run_dir holds
checkpoint_every: 1          # at least this many chunks between checkpoints ...
checkpoint_minutes: 5        # ... and this many minutes (0: every checkpoint_every chunks)
keep_checkpoints: 3          # the newest N checkpoints are kept (0: none written at all)
progress: auto               # auto (a bar on a terminal, plain lines otherwise) | bar | lines | off

ppo:                         # App. D
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.2
  value_coef: 0.5
  ent_coef: 0.0
  policy_lr: 0.0003          # also the total-reward critic's
  ext_value_lr: 0.0001       # extrinsic critic V_zeta
  epochs: 10                 # N
  minibatch_size: 64         # L_mini
  max_grad_norm: 0.5
  normalize_reward: true     # delayed reward / running std of its discounted return (VecNormalize)
  hidden: [64, 64]
