# toy: a point mass in the plane with no physics engine (amf_jax/envs.py, ToyEnv), for tests of
# the trainer's logic; it compiles in about a second. beta and alpha_lr as Hopper's.
name: toy
delay: 40
episode_length: 1000
solver_iterations: 1         # unused: no MuJoCo solver
ls_iterations: 4
beta: 0.02
alpha_lr: 0.01
budget: 100000
