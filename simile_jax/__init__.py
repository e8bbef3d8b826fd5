"""simile-jax: imitation learning with sequential information (SIMILE) in JAX."""

__version__ = "0.1.0"
