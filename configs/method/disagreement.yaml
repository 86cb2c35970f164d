# @package _global_
# Disagreement (Pathak et al. 2019): 5 deterministic models, variance of their predictions.
# beta per environment: Table 1, Disagreement row (env.beta=... still overrides).
defaults:
  - amf@method
  - _self_
method:
  name: disagreement
  num_models: 5
method_table:
  beta: {ant: 0.00003, hopper: 0.003, halfcheetah: 0.003, humanoid: 0.0003,
         inverted_pendulum: 0.001, walker2d: 0.1, toy: 0.003}
env:
  beta: ${method_table.beta.${env.name}}
