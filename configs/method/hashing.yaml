# @package _global_
# SimHash counts (Tang et al. 2017): k-bit sign hash of the normalised state, bonus 1/sqrt(n).
# beta per environment: Table 1, Hashing row (env.beta=... still overrides).
defaults:
  - amf@method
  - _self_
method:
  name: hashing
method_table:
  beta: {ant: 0.0001, hopper: 0.01, halfcheetah: 0.00001, humanoid: 0.1,
         inverted_pendulum: 0.0001, walker2d: 0.003, toy: 0.01}
env:
  beta: ${method_table.beta.${env.name}}
