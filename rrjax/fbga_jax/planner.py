"""FBGA: the forward-backward velocity planner under generic g-g-v limits, in JAX.

Same semantics as the authors' C++ library (Piazza et al., RA-L 2026; PyPI ``fbga-py``,
``fbga_py.Fb2d``):

* nodes ``s_i`` with curvature ``kappa_i``; each segment ``[s_i, s_{i+1}]`` (length ``L_i``)
  has a constant ``ax_i`` and ``v(s)^2 = v_i^2 + 2 ax_i (s - s_i)``; ``ay = kappa v^2``.
* **lateral cap** ``vmax_i``: the smallest root of ``|kappa_i| v^2 = ay_lim(v) - tol`` (top
  speed where ``|kappa_i| < 1e-4`` or no root), the last one capped by the end speed.
* **forward pass** from ``v0 = min(v_start, vmax_0)``: the largest ``ax`` allowed at the start
  node (or the one reaching ``vmax_{i+1}`` exactly, if allowed) is taken if the end node is
  inside the envelope; otherwise the end node is put on the envelope's boundary (the root of
  the C++ signed distance ``+ tol``); a segment with no feasible ``ax`` is ``FORWARD_NAN`` and
  keeps its speed.
* **backward pass** from the end: a forward segment that already lands on the next speed is
  kept (FORWARD); else the mean acceleration is used when feasible at both ends (TRANSITION);
  else the start node is put on the braking boundary (BACKWARD); ``BACKWARD_NAN`` otherwise.
* ``fbga_cyclic``: ``compute_cyclic``'s two passes (a run from top speed, then one whose start
  and end speed are ``min(v_start, v_end)`` of the first). ``mode="fixed_point"`` repeats the
  second pass until ``v(start) = v(end)`` (a true periodic profile; documented improvement).

Everything is ``lax.scan`` with fixed iteration counts; branches are ``jnp.where``. Root
solves are closed forms (ellipse, box, piecewise-linear lateral limit) refined by a fixed
number of Newton steps where the shape needs them; their gradients come from the implicit
function theorem at the active constraint (one Newton step with a stopped derivative on the
converged root), never from differentiating the iterations.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from rrjax.fbga_jax.common import Profile, V_TOP
from rrjax.fbga_jax.ggv import GGV
from rrjax.fbga_jax.passes import solve_profile

# ---------------------------------------------------------------------- public API
def _check_inputs(s, kappa, v0, ggv):
    """Python-boundary checks (skipped under tracing, where infeasibility is a flag)."""
    if not isinstance(ggv, GGV):
        raise TypeError(f"ggv must be a rrjax.fbga_jax.GGV, got {type(ggv).__name__}")
    for name, a in (("s", s), ("kappa", kappa), ("v0", v0)):
        if isinstance(a, jax.core.Tracer):
            return
    s_np, k_np = np.asarray(s), np.asarray(kappa)
    if s_np.ndim < 1 or s_np.shape[-1] < 2:
        raise ValueError(f"s must have at least 2 nodes, got shape {s_np.shape}")
    if k_np.shape != s_np.shape:
        raise ValueError(f"kappa must have the shape of s {s_np.shape}, got {k_np.shape}")
    if not np.all(np.isfinite(s_np)) or not np.all(np.isfinite(k_np)):
        raise ValueError("s and kappa must be finite (found NaN or inf)")
    bad = np.argwhere(np.diff(s_np, axis=-1) <= 0)
    if bad.size:
        i = tuple(bad[0])
        raise ValueError(f"s must increase strictly: s[{i[-1] + 1}] <= s[{i[-1]}] at batch index {i[:-1]}")
    v0_np = np.asarray(v0)
    if not np.all(np.isfinite(v0_np)) or np.any(v0_np < 0):
        raise ValueError(f"v0 must be a finite speed >= 0 m/s, got {v0_np}")


@functools.partial(jax.jit, static_argnames=("solver", "newton_steps"))
def _fbga_jit(s, kappa, v0, v_end, ggv, solver, newton_steps):
    return solve_profile(s, kappa, v0, v_end, ggv, solver, newton_steps)


def auto_newton_steps(ggv: GGV, newton_steps=None) -> int:
    """``newton_steps`` if given, else the count the envelope's static shape needs: 0 where
    the closed form is exact (a constant-limit ellipse or box, at any scale), else 8. Decide
    it on a concrete envelope, outside traced code."""
    if newton_steps is not None:
        return int(newton_steps)
    try:
        shapes = {float(ggv.p_acc), float(ggv.p_brk)}
    except jax.errors.ConcretizationTypeError:
        return 8
    exact = ggv.v_grid.shape[-1] == 1 and shapes <= {2.0, float("inf")}
    return 0 if exact else 8


def _pick_solver(solver, dtype):
    """``None`` -> ``"cpp"`` in float64, ``"exact"`` otherwise; ``"cpp"`` needs float64 (its
    1e-10 stopping tests and early stops are the C++'s; in float32 they stop far from roots)."""
    is64 = jnp.dtype(dtype) == jnp.float64
    if solver is None:
        return "cpp" if is64 else "exact"
    if solver == "cpp" and not is64:
        raise ValueError("solver='cpp' reproduces the C++ library in float64 only; enable "
                         "jax_enable_x64 or use solver='exact' for float32")
    if solver not in ("cpp", "exact"):
        raise ValueError(f"solver must be 'cpp' or 'exact', got {solver!r}")
    return solver


def fbga(s, kappa, v0, ggv: GGV, v_end=None, *, solver: str | None = None,
         newton_steps: int | None = None) -> Profile:
    """Time-optimal speed profile over an open horizon (C++ ``Fb2d::compute``).

    Args:
      s: (N,) strictly increasing arc lengths [m] (non-uniform grids allowed).
      kappa: (N,) curvature at the nodes [1/m].
      v0: start speed [m/s] (capped by the lateral limit at s[0]).
      ggv: the envelope.
      v_end: cap on the end speed [m/s]; default the envelope's ``v_max`` (C++ ``vfmax``).
      solver: ``"cpp"`` (the default in float64) runs the C++ library's root finder step for
        step, so node speeds match ``fbga_py`` to ~1e-10 m/s, including the places where that
        finder stops early on a flat stretch (float64 only); ``"exact"`` solves the same boundary equations in closed
        form (plus ``newton_steps`` Newton refinements; default 0 for constant-limit ellipses
        and boxes, where the closed form is exact, else 8): no inner loops, ~20x faster in batch, and identical to ``"cpp"`` except
        where the C++ finder stops early; the default in float32. Use ``"exact"`` for batched
        rollouts and tuning.

    Returns:
      :class:`Profile`. Batch with ``jax.vmap`` (``in_axes`` over any of the arguments).
    """
    _check_inputs(s, kappa, v0, ggv)
    s = jnp.asarray(s)
    dtype = s.dtype if jnp.issubdtype(s.dtype, jnp.floating) else jnp.result_type(float)
    s = s.astype(dtype)
    v_end = ggv.v_max if v_end is None else v_end
    solver = _pick_solver(solver, dtype)
    return _fbga_jit(s, jnp.asarray(kappa, dtype), jnp.asarray(v0, dtype),
                     jnp.asarray(v_end, dtype), ggv, solver, auto_newton_steps(ggv, newton_steps))


def _cyclic(s, kappa, ggv, mode, passes, solver, newton_steps):
    top = jnp.minimum(ggv.v_max, V_TOP)
    solve = lambda v_c: solve_profile(s, kappa, v_c, v_c, ggv, solver, newton_steps)
    prof = solve(top)
    prof = solve(jnp.minimum(prof.v[0], prof.v[-1]))
    if mode == "paper":
        return prof

    def again(prof, _):
        return solve(jnp.minimum(prof.v[0], prof.v[-1])), None

    prof, _ = jax.lax.scan(again, prof, None, length=passes - 1)
    closed = jnp.abs(prof.v[0] - prof.v[-1]) <= 1e-9 * jnp.maximum(1.0, prof.v[0])
    return prof._replace(feasible=prof.feasible & closed)


_cyclic_jit = jax.jit(_cyclic, static_argnums=(3, 4, 5, 6))


def fbga_cyclic(s, kappa, ggv: GGV, mode: str = "paper", passes: int = 4, *,
                solver: str | None = None, newton_steps: int | None = None) -> Profile:
    """Speed profile of a closed lap; ``s[-1]`` is the lap length, node N-1 is node 0 again.

    Args:
      s, kappa: (N,) nodes of the closed lap, including the closing node (``kappa[-1]`` should
        equal ``kappa[0]``).
      mode: ``"paper"`` — the C++ ``compute_cyclic``: one run from top speed, then one whose
        start and end speeds are ``min(v_start, v_end)`` of the first (what the authors
        ship; through the Python binding, two calls of ``compute``); ``"fixed_point"`` —
        repeat that second pass up to ``passes`` times in all, so that ``v(start) = v(end)``
        (a periodic profile; ``feasible`` is False if it did not close).
      solver, newton_steps: as in :func:`fbga`.
    """
    _check_inputs(s, kappa, 0.0, ggv)
    if mode not in ("paper", "fixed_point"):
        raise ValueError(f"mode must be 'paper' or 'fixed_point', got {mode!r}")
    s = jnp.asarray(s, dtype=jnp.result_type(float))
    kappa = jnp.asarray(kappa, dtype=s.dtype)
    solver = _pick_solver(solver, s.dtype)
    return _cyclic_jit(s, kappa, ggv, mode, max(int(passes), 1), solver,
                       auto_newton_steps(ggv, newton_steps))
