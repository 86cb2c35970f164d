# Single-model surprise (Achiam & Sastry 2017): AMF with K = 1, 1-step learning progress.
# beta: env.beta, Table 1's Single Surprise row (the env YAMLs).
defaults:
  - amf
  - _self_
name: surprise
num_models: 1
fusion: mean                 # with one input every fusion is the identity
