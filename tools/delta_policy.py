#!/usr/bin/env python3
"""Writes a policy file as its difference from a parent policy kept in git: 8-bit, per row.

A line trained on from a kept model changes its weights by a few percent of themselves, and
git stores a whole policy at 2.97 MB (1.48 MB as f16) whatever it changed: the weights'
bytes hardly compress. Stored as the difference from its parent, each parameter row quantized
to int8 with its own scale (max |difference| / 127), the file is about 0.6 MB in git. keyest
reads it as it reads a whole file (`PolicyWeights::load`): it finds the parent by the path
kept in the metadata (relative to the repository root, looked for above the delta file and in
the working directory), checks the parent's sha256, and adds the differences in f32. A delta
of a delta is refused. The normalizers' f64 statistics and the metadata are kept exactly.

Each parameter changes by at most half its row's step (max |difference| / 254): the script
prints the largest change and its tensor, and checks the file it wrote by rebuilding the child.

Usage: python tools/delta_policy.py PARENT.safetensors CHILD.safetensors OUT.safetensors
PARENT is given relative to the repository root (it is what the metadata keeps) and must be
a whole file. OUT may be CHILD itself (replaced atomically). Needs `pip install safetensors numpy`.
"""
import hashlib
import json
import os
import sys

import numpy as np
from safetensors.numpy import load_file, save_file

SCALE_SUFFIX = ".delta_scale"


def metadata(path):
    with open(path, "rb") as f:
        n = int.from_bytes(f.read(8), "little")
        meta = json.loads(f.read(n)).get("__metadata__", {})
    if meta.get("format") != "keyest-policy":
        sys.exit(f"{path}: metadata format is {meta.get('format')!r}, not a keyest policy file")
    return meta


def row_scales(d):
    """One scale per output row of a matrix, one for a vector; a zero row keeps scale 1."""
    peak = np.abs(d).max(axis=1) if d.ndim == 2 else np.array([np.abs(d).max() if d.size else 0.0])
    return np.where(peak > 0, peak / 127.0, 1.0).astype(np.float32)


def widen(scale, d):
    return scale[:, None] if d.ndim == 2 else scale


def main(parent_path, child_path, out):
    if os.path.isabs(parent_path):
        sys.exit(f"{parent_path}: give the parent relative to the repository root")
    parent_meta, child_meta = metadata(parent_path), metadata(child_path)
    if "delta_parent" in parent_meta:
        sys.exit(f"{parent_path}: is itself a delta; the parent must be a whole file")
    for key in ("variant", "network"):
        if parent_meta.get(key) != child_meta.get(key):
            sys.exit(f"{key} differs: parent {parent_meta.get(key)}, child {child_meta.get(key)}")
    parent, child = load_file(parent_path), load_file(child_path)
    before = os.path.getsize(child_path)
    tensors = {}
    worst_abs, worst_name = 0.0, None
    for name, t in child.items():
        if name.startswith("normalizer."):
            tensors[name] = t
            continue
        if name not in parent or parent[name].shape != t.shape:
            sys.exit(f"{name}: not in the parent with shape {t.shape}")
        if not np.isfinite(t).all():
            sys.exit(f"{child_path}: tensor {name} holds NaN or infinity")
        base = parent[name].astype(np.float32)
        d = t.astype(np.float32) - base
        scale = row_scales(d)
        q = np.clip(np.round(d / widen(scale, d)), -127, 127).astype(np.int8)
        rebuilt = base + q.astype(np.float32) * widen(scale, d)
        change = float(np.abs(rebuilt - t).max()) if t.size else 0.0
        if change > worst_abs:
            worst_abs, worst_name = change, name
        tensors[name] = q
        tensors[name + SCALE_SUFFIX] = scale
    with open(parent_path, "rb") as f:
        sha = hashlib.sha256(f.read()).hexdigest()
    meta = dict(child_meta, delta_parent=parent_path, delta_parent_sha256=sha)
    tmp = out + ".tmp"
    save_file(tensors, tmp, metadata=meta)
    os.replace(tmp, out)
    # Check the file as written: rebuilt, every parameter within the step of the child.
    back = load_file(out)
    for name, t in child.items():
        if name.startswith("normalizer."):
            assert np.array_equal(back[name], t), name
            continue
        d = back[name].astype(np.float32) * widen(back[name + SCALE_SUFFIX], t)
        err = np.abs(parent[name].astype(np.float32) + d - t).max() if t.size else 0.0
        assert err <= worst_abs + 1e-12, (name, err)
    print(
        f"{out}: {before:,} -> {os.path.getsize(out):,} bytes, a delta of {parent_path}; "
        f"largest parameter change {worst_abs:.2e} ({worst_name})"
    )


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    main(*sys.argv[1:])
