# The paper's method: K Gaussian models, EM mixing weights, alpha-fusion learned by meta-gradient.
# beta: env.beta, Table 1's Single Surprise row (the env YAMLs). Static fusions of Fig. 3b:
# method.fusion=min|mean|max, or fixed (alpha held at method.alpha_init).
name: amf
num_models: 2                # K (Fig. 3c-d: 2 or 3 suit all six environments)
fusion: alpha                # alpha (meta-learned) | fixed (alpha held at alpha_init) | min | mean | max
alpha_init: 0.0
meta_inner: adam             # inner step of the meta-objective: adam (LIRPG) | sgd
meta_eps: 1.0e-5             # alpha's Adam epsilon (LIRPG's meta-optimiser; optax's default 1e-8)
meta_clip: 0.5               # global-norm clip of alpha's gradient (LIRPG); 0 = none
meta_normalizer: hold        # eq. 16's denominator inside J: hold (stop-gradient; chosen on the
                             # issue 18 runs, REPORT section 5) | differentiate (first version)
center: 0.0                  # c in [0, 1]: eq. 16 as (f - c mean f) / max(|mean f|, 1); 0 = paper
ensemble_weight: 1.0         # w in [0, 1]: r^j = w (log q_j - log gamma_j) + progress; 1 = eq. 15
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
  schedule: phase            # phase: others and q held at l-1 for the phase, then EM with the
                             # l-1 models (the authors' code) | step: EM at every step (old)
  init: orthogonal           # orthogonal (hidden sqrt 2, output out_init_scale) | glorot (old)
  out_init_scale: 0.01       # output layer scale: every model starts near N(0, I)
  line_search: auto          # trust-region backtracking: auto (sequential on CPU, else
                             # parallel) | parallel (all candidates at once) | sequential
  fisher_every: 1            # Fisher-vector products on every n-th sample (authors' TRPO: 5)
# Fields the other methods read (they all start from this file; amf ignores them).
meta_lr: null                # meta-parameter Adam lr; null -> env.alpha_lr (App. D's delta_alpha)
ext_coef: 1.0                # r_total = ext_coef * r_ext + env.beta * r_int (module: 0 / 0.01)
activation: tanh             # amf_nn: tanh | linear
fusion_hidden: 0             # amf_nn: hidden width, 0 -> 2K (App. E)
h: 0.0                       # infogain: homeostatic weight (Table 1)
feature_size: 64             # curiosity, infogain: ICM feature width
forward_weight: 0.2          # curiosity, infogain: ICM's (1 - w) L_inverse + w L_forward
hash_bits: 32                # hashing: SimHash code length k
hash_tables: 3               # hashing: count-min sketch rows
hash_buckets: 1048576        # hashing: counters per row
