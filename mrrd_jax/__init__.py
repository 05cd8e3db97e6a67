"""mrrd_jax: JAX-native Multi-Robot Rolling Diffusion."""

__version__ = "0.1.0"
