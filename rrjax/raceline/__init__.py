"""Offline minimum-time racelines under g-g-v limits (CasADi + IPOPT)."""

from rrjax.raceline.ocp import OCPResult, RacelineError, solve_min_time

__all__ = ["solve_min_time", "OCPResult", "RacelineError"]
