"""The CLI's argument checks and printing, shared by ``rrjax.cli`` (the parser) and
``rrjax.commands`` (the sub-commands): clear errors before any work starts."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path


EXIT_CRASHED = 3   # rrjax simulate: the run finished and its files are written, but the car crashed


def rounded(obj, digits: int = 4):
    """``obj`` with floats rounded to ``digits`` significant digits, for printing (the files
    keep full precision)."""
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}")
    if isinstance(obj, dict):
        return {k: rounded(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [rounded(v, digits) for v in obj]
    return obj


def show(obj) -> str:

    return json.dumps(rounded(obj), indent=2)


def check_out(args) -> None:
    """``--out`` is created by the command itself and nothing above it: a directory whose
    parent exists (or, for ``track show`` / ``track export``, a file whose folder exists)."""
    out = getattr(args, "out", None)
    if out is None:
        return
    path = Path(out)
    wants_file = getattr(args, "track_command", None) in ("show", "export")
    if wants_file:
        if path.is_dir():
            raise ValueError(f"--out {out}: is a directory; expected a file to write")
        if path.exists() and not getattr(args, "force", False):
            raise ValueError(f"--out {out}: the file exists; pass --force to overwrite it")
    elif path.exists() and not path.is_dir():
        raise ValueError(f"--out {out}: is a file; expected a directory (new or existing)")
    parent = path.resolve().parent
    if not parent.is_dir():
        raise ValueError(f"--out {out}: the folder {parent} does not exist (rrjax creates "
                         "only the output itself)")
    # can it be written? (before any work: an OSError here names the path, main says so)
    # (nothing is left behind: a bad argument found later leaves no empty --out)
    if wants_file or path.is_dir():
        probe = (parent if wants_file else path) / f".rrjax-write-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    else:
        path.mkdir()
        path.rmdir()


def check_laps(args) -> None:
    from rrjax.limits import MAX_LAPS

    laps = getattr(args, "laps", None)
    if laps is not None and not 1 <= laps <= MAX_LAPS:
        raise ValueError(f"--laps must be 1 to {MAX_LAPS}, got {laps}")


def parse_start(text):
    if text is None:
        return None
    try:
        x, y = (float(v) for v in str(text).split(","))
    except ValueError:
        raise ValueError(f"--start must be X,Y in metres (e.g. 1.5,-2), got {text!r}") from None
    return x, y


def track_options(args) -> dict:
    """The map options of ``args`` as :func:`rrjax.scenario.resolve_track` keywords (set
    ones only)."""
    opts = {"direction": getattr(args, "direction", None),
            "start": parse_start(getattr(args, "start", None)),
            "smoothing_rms": getattr(args, "smoothing", None)}
    return {k: v for k, v in opts.items() if v is not None}


def inspect_map(args) -> None:
    """``--inspect PNG``: the map import's corridor and centre line drawn over its image."""
    out = getattr(args, "inspect", None)
    if out is None:
        return
    from rrjax.scenario import resolve_track
    from rrjax.track.plot import plot_track

    spec = getattr(args, "track", None)
    if spec is None or Path(str(spec)).suffix.lower() not in (".yaml", ".yml"):
        raise ValueError(f"--inspect draws a map.yaml import; --track is {spec!r}")
    check_track_args(args)
    plot_track(resolve_track(spec, **track_options(args)), out, map_yaml=spec)
    print(f"wrote {out} (the extracted corridor over {spec})", file=sys.stderr)


def check_track_args(args) -> None:
    """Validate --track (and the map options) before any work."""
    from rrjax.scenario import check_track_spec

    check_track_spec(args.track)
    parse_start(getattr(args, "start", None))
    sm = getattr(args, "smoothing", None)
    if sm is not None and not sm >= 0:
        raise ValueError(f"--smoothing must be a distance >= 0 m, got {sm}")


def check_common(args) -> None:
    """Every argument that names something is checked before any slow work starts."""
    from rrjax.dynamics import preset
    from rrjax.scenario import check_envelope_spec

    if getattr(args, "track", None) is not None:
        check_track_args(args)
    if getattr(args, "ggv", None) is not None and \
            args.ggv not in getattr(args, "extra_envelopes", ()):
        check_envelope_spec(args.ggv)
    if getattr(args, "preset", None) is not None:
        preset(args.preset)
    v = getattr(args, "v_max", None)
    if v is not None and not v > 0:
        raise ValueError(f"--v-max must be a speed > 0 m/s, got {v}")
