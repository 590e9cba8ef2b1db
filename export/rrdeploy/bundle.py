"""Deploy bundles: ``manifest.json`` + ``arrays.npz``, verified before use against the schema
(:mod:`rrdeploy.schema`)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from rrdeploy import schema

SCHEMA_VERSION = schema.SCHEMA_VERSION
READS = (1, SCHEMA_VERSION)


class BundleError(ValueError):
    """A bundle that is missing, malformed, tampered with or of another schema."""


def array_sha256(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(str(a.dtype).encode())
    h.update(str(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def load_bundle(path) -> tuple[dict, dict]:
    """``(manifest, arrays)`` after checking schema, names, shapes, dtypes and hashes."""
    path = Path(path)
    mf, az = path / "manifest.json", path / "arrays.npz"
    for f in (mf, az):
        if not f.exists():
            raise BundleError(f"{path}: not a bundle ({f.name} missing)")
    try:
        manifest = json.loads(mf.read_text())
    except json.JSONDecodeError as e:
        raise BundleError(f"{mf}: not valid JSON ({e})") from None
    version = manifest.get("schema_version") if isinstance(manifest, dict) else None
    if version not in READS:
        raise BundleError(f"{mf}: schema_version {version!r}, this rrdeploy reads "
                          f"{' and '.join(map(str, READS))}")
    if not isinstance(manifest.get("stack"), dict):
        raise BundleError(f"{mf}: no 'stack' description (controller, steering, velocity)")
    try:
        with np.load(az, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:          # a flipped byte: BadZipFile, a CRC or header error, ...
        raise BundleError(f"{az}: unreadable ({type(e).__name__}: {e}): corrupted or "
                          "tampered") from None
    listed = manifest.get("arrays", {})
    missing = sorted(set(listed) - set(arrays))
    extra = sorted(set(arrays) - set(listed))
    if missing or extra:
        raise BundleError(f"{az}: arrays {missing} listed but absent, {extra} present but "
                          "not listed in the manifest")
    for k, spec in listed.items():
        a = arrays[k]
        if list(a.shape) != spec["shape"] or str(a.dtype) != spec["dtype"]:
            raise BundleError(f"{az}: array {k!r} is {a.dtype}{list(a.shape)}, the manifest "
                              f"says {spec['dtype']}{spec['shape']}")
        if array_sha256(a) != spec["sha256"]:
            raise BundleError(f"{az}: array {k!r} does not match its sha256 in the manifest "
                              "(tampered or corrupted)")
    try:
        arrays = schema.upgrade(arrays, version)
        schema.check(arrays, manifest["stack"], str(az))
    except ValueError as e:
        raise BundleError(str(e)) from None
    return manifest, arrays
