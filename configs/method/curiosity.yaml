# @package _global_
# ICM (Pathak et al. 2017): forward error in a learned feature space with an inverse model.
# beta per environment: Table 1, Curiosity row (env.beta=... still overrides).
defaults:
  - amf@method
  - _self_
method:
  name: curiosity
method_table:
  beta: {ant: 0.01, hopper: 0.01, halfcheetah: 0.0001, humanoid: 0.1, inverted_pendulum: 0.003,
         walker2d: 0.03, toy: 0.01}
env:
  beta: ${method_table.beta.${env.name}}
