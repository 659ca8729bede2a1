"""eventvla-jax: Event-VLA (action-conditioned event fusion for VLA policies) in JAX."""
__version__ = "0.1.0"
