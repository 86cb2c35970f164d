# @package _global_
# LIRPG's intrinsic-reward module r_eta(s, a) in [-1, 1] (Zheng et al. 2018), eta meta-learned.
# r_total = ext_coef * r_ext + env.beta * r_eta, no normalisation (16) (App. D). Per environment
# the variant App. D found better: "Module 0" (ext_coef 0) on Hopper and Walker2d, "Module
# 0.01" on Ant, HalfCheetah, Humanoid; InvertedPendulum tuned to ext 1.0, intrinsic 0.003.
# method.ext_coef=0 / 0.01 and env.beta=... override.
defaults:
  - amf@method
  - _self_
method:
  name: module
  meta_lr: 0.0001            # LIRPG's MuJoCo lr for the intrinsic-reward module
  ext_coef: ${method_table.ext_coef.${env.name}}
method_table:
  ext_coef: {ant: 0.01, hopper: 0.0, halfcheetah: 0.01, humanoid: 0.01, inverted_pendulum: 1.0,
             walker2d: 0.0, toy: 0.0}
  beta: {ant: 1.0, hopper: 1.0, halfcheetah: 1.0, humanoid: 1.0, inverted_pendulum: 0.003,
         walker2d: 1.0, toy: 1.0}
env:
  beta: ${method_table.beta.${env.name}}
