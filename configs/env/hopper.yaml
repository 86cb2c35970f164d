# hopper, delayed by 40 steps. beta: Table 1, Single Surprise row (shared by AMF); alpha_lr: App. D;
# budget: Fig. 2 (3M for the top row, 1M for the bottom row).
name: hopper
delay: 40
episode_length: 1000
solver_iterations: 1         # MJX Newton iterations (docs/design.md §5; brax's default is 4 for some)
ls_iterations: 4
beta: 0.02
alpha_lr: 0.01
budget: 3000000
