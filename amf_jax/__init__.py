"""amf_jax: adaptive multi-model fusion intrinsic rewards for sparse-reward RL in JAX/Brax."""

__version__ = "0.1.0"
