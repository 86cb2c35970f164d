# App. F: 10 deterministic next-state models, squared errors fused by the alpha-mean (eq. 4),
# alpha meta-learned. beta: env.beta (Single Surprise row, as the proposed method).
defaults:
  - amf
  - _self_
name: amf_mse
num_models: 10
