# halfcheetah, delayed by 40 steps. beta: Table 1, Single Surprise row (shared by AMF); alpha_lr: App. D;
# budget: Fig. 2 (3M for the top row, 1M for the bottom row).
name: halfcheetah
delay: 40
episode_length: 1000
# brax's own 4 / 50. At 1 / 4 (the other envs' setting) random actions blew the physics up:
# |obs| 150-180 in the first 48k steps (30 at 4 / 50), then 1e10 and NaN at step 3,626 of env 8
# of 16 (AMF stopped at its first iteration after the warm-up). 2 / 8 stayed finite for 96k
# steps with |obs| <= 42: a faster option, not checked further.
solver_iterations: 4
ls_iterations: 50
beta: 0.0003
alpha_lr: 0.01
budget: 1000000
