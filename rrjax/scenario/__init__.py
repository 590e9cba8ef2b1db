"""The scenario layer: the one place where the user's words become a closed-loop run.

* :func:`resolve_track` (``A``, ``B``, a TUM CSV, a ForzaETH ``global_waypoints.json``, a ROS
  ``map.yaml``), :func:`resolve_envelope` (``cautious``, ``nominal``, ``extended``, a TUM
  ``ggv.csv``; always with a top speed), :func:`resolve_msnn` (an MS-NN directory) and
  :func:`reference` (the raceline, memoised by value) in :mod:`~rrjax.scenario.resolve`;
* :func:`build` -> :class:`Scenario` (reference, config, params) in
  :mod:`~rrjax.scenario.build`;
* the vocabulary: :class:`~rrjax.stack.Stack` (one stack choice, ``pp-msnn-fbga``),
  :data:`~rrjax.stack.LAP_METRICS` (the per-lap numbers every report uses).
"""

from rrjax.scenario.build import Scenario, build, paper_lookahead
from rrjax.scenario.resolve import (ENVELOPE_NAMES, TOP_SPEED_SHARE, check_envelope_spec,
                                    check_track_spec, envelope_top_speed, is_builtin,
                                    offline_precision, reference, resolve_envelope,
                                    resolve_msnn, resolve_track, track_label)
from rrjax.stack import LAP_METRICS, STACK_NAMES, Stack

__all__ = ["build", "Scenario", "paper_lookahead", "Stack", "STACK_NAMES", "LAP_METRICS",
           "resolve_track", "resolve_envelope", "resolve_msnn", "reference", "check_track_spec",
           "check_envelope_spec", "is_builtin", "track_label", "offline_precision",
           "envelope_top_speed", "ENVELOPE_NAMES", "TOP_SPEED_SHARE"]
