"""Parity tests run in float64 (docs/ARCHITECTURE.md, "Conventions"); float32 paths cast explicitly."""

import jax

jax.config.update("jax_enable_x64", True)
