# App. E: AMF's K Gaussian models fused by a meta-learned network, one hidden layer of 2K.
# beta: env.beta (Single Surprise row, as the proposed method); lr: env.alpha_lr.
defaults:
  - amf
  - _self_
name: amf_nn
num_models: 2                # App. E compares at K = 2
activation: tanh             # tanh (Fig. 6) | linear
fusion_hidden: 0             # 0 -> 2K
