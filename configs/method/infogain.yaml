# @package _global_
# Information gain with homeostatic regulation (de Abril & Kanai 2018), weight h.
# beta and h per environment: Table 1, Information Gain row (env.beta=..., method.h=...
# still override).
defaults:
  - amf@method
  - _self_
method:
  name: infogain
  h: ${method_table.h.${env.name}}
method_table:
  beta: {ant: 0.01, hopper: 0.1, halfcheetah: 0.0001, humanoid: 0.01, inverted_pendulum: 0.0001,
         walker2d: 0.03, toy: 0.1}
  h: {ant: 4.0, hopper: 4.0, halfcheetah: 4.0, humanoid: 2.0, inverted_pendulum: 4.0,
      walker2d: 2.0, toy: 4.0}
env:
  beta: ${method_table.beta.${env.name}}
