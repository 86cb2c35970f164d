# The paper's method: K Gaussian models, EM mixing weights, alpha-fusion learned by meta-gradient.
name: amf
num_models: 2                # K (Fig. 3c-d: 2 or 3 suit all six environments)
fusion: alpha                # alpha (meta-learned) | fixed (alpha held at alpha_init) | min | mean | max
alpha_init: 0.0
meta_inner: adam             # inner step of the meta-objective: adam (LIRPG) | sgd
model_target: next           # model target: next (normalised s') | delta (normalised s' - s)
model:                       # eq. 10 and App. D
  hidden: [64, 64]
  kappa: 0.001
  c_reg: 0.01
  cg_iters: 10
  cg_damping: 0.01
  backtrack_iters: 10
  backtrack_ratio: 0.5
  accept_ratio: 1.5
  batch_size: 2048           # L'
  minibatch_size: 64         # L'_mini
  epochs: 4                  # N'
  optimizer: trust_region    # trust_region | adam
  adam_lr: 0.001
