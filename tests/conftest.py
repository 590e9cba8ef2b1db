"""Parity tests run in float64 (ARCHITECTURE.md, "Precision"); float32 paths cast explicitly."""

import jax

jax.config.update("jax_enable_x64", True)
