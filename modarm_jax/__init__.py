"""modarm_jax: JAX-accelerated batched search engine for designing modular robot arms."""

from modarm_jax.errors import DesignError, LibraryError, ModarmError, TaskError

__all__ = ["ModarmError", "LibraryError", "DesignError", "TaskError"]
