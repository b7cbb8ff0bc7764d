"""Test configuration: float64 everywhere, as the package requires on CPU."""

import jax

jax.config.update("jax_enable_x64", True)
