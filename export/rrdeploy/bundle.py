"""Deploy bundles: ``manifest.json`` + ``arrays.npz``, verified before use against the schema
(:mod:`rrdeploy.schema`)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from rrdeploy import schema
from rrdeploy.twins import check_supported

SCHEMA_VERSION = schema.SCHEMA_VERSION
READS = (1, 2, SCHEMA_VERSION)
HASHED_FROM = 3             # schema versions from this one carry ``manifest_sha256``


class BundleError(ValueError):
    """A bundle that is missing, malformed, tampered with or of another schema."""


def array_sha256(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(str(a.dtype).encode())
    h.update(str(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def manifest_sha256(manifest: dict) -> str:
    """The sha256 of a manifest's canonical JSON, its own ``manifest_sha256`` left out (the
    array hashes are in it, so this covers the whole bundle)."""
    body = {k: v for k, v in manifest.items() if k != "manifest_sha256"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def load_bundle(path) -> tuple[dict, dict]:
    """``(manifest, arrays)`` after checking the schema, the manifest's hash and fields, and
    every array's name, shape, dtype, hash, finiteness and range."""
    path = Path(path)
    mf, az = path / "manifest.json", path / "arrays.npz"
    if not path.is_dir():
        raise BundleError(f"{path}: not a bundle (no such directory)")
    for f in (mf, az):
        if not f.is_file():
            raise BundleError(f"{path}: not a bundle ({f.name} missing)")
    try:
        manifest = json.loads(mf.read_bytes().decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BundleError(f"{mf}: not valid JSON ({e})") from None
    except OSError as e:
        raise BundleError(f"{mf}: unreadable ({e.strerror or e})") from None
    if not isinstance(manifest, dict):
        raise BundleError(f"{mf}: expected a JSON object, got {type(manifest).__name__}")
    version = manifest.get("schema_version")
    if version not in READS:
        raise BundleError(f"{mf}: schema_version {version!r}, this rrdeploy reads "
                          f"{', '.join(map(str, READS))}")
    if version >= HASHED_FROM:
        want = manifest.get("manifest_sha256")
        if not isinstance(want, str):
            raise BundleError(f"{mf}: manifest_sha256 is missing (schema {version} bundles "
                              "carry the manifest's own hash)")
        if manifest_sha256(manifest) != want:
            raise BundleError(f"{mf}: the manifest does not match its manifest_sha256 "
                              "(edited, tampered or corrupted)")
    try:
        schema.check_stack(manifest.get("stack"), str(mf))
        check_supported(manifest["stack"], str(mf))
    except ValueError as e:
        raise BundleError(str(e)) from None
    listed = manifest.get("arrays")
    if not isinstance(listed, dict) or not all(isinstance(v, dict) for v in listed.values()):
        raise BundleError(f"{mf}: 'arrays' must map each array's name to its shape, dtype "
                          "and sha256")
    for k, spec in listed.items():
        for field in ("shape", "dtype", "sha256"):
            if field not in spec:
                raise BundleError(f"{mf}: arrays.{k}.{field} is missing")
    try:
        with np.load(az, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:          # a flipped byte: BadZipFile, a CRC or header error, ...
        raise BundleError(f"{az}: unreadable ({type(e).__name__}: {e}): corrupted or "
                          "tampered") from None
    missing = sorted(set(listed) - set(arrays))
    extra = sorted(set(arrays) - set(listed))
    if missing or extra:
        raise BundleError(f"{az}: arrays {missing} listed but absent, {extra} present but "
                          "not listed in the manifest")
    for k, spec in listed.items():
        a = arrays[k]
        if list(a.shape) != list(spec["shape"]) or str(a.dtype) != str(spec["dtype"]):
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
