"""Limits every entry point checks before any work, in a module without JAX (the CLI reads
them before it imports anything heavy)."""

# the most laps one run may ask for (checked by the CLI and sweeps before any work)
MAX_LAPS = 1000
