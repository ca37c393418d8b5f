#!/usr/bin/env python3
"""Writes a compact copy of a policy file: its f32 parameters as f16, everything else as it is.

A kept model's policy is 3.2 MB of f32 that git's compression barely shrinks; in f16 it is half
that, which is what lets another line fit under the repository's history limit. keyest reads
the copy as it reads the original (every 16-bit parameter widened to f32 on load; NaN and
infinity refused by tensor name). The normalizers' f64 statistics and the metadata are kept
exactly. Rounding to f16 changes each parameter by at most 2^-11 of itself (weights under
6.1e-5 are stored as subnormals, to within 6e-8): the script prints the largest change and
its tensor, and refuses a tensor whose values f16 cannot hold.

Usage: python tools/half_policy.py POLICY.safetensors OUT.safetensors
OUT may be POLICY itself (replaced atomically). Needs `pip install safetensors numpy`.
"""
import json
import os
import sys

import numpy as np
from safetensors.numpy import load_file, save_file

F16_MAX = float(np.finfo(np.float16).max)


def main(path, out):
    with open(path, "rb") as f:
        n = int.from_bytes(f.read(8), "little")
        meta = json.loads(f.read(n)).get("__metadata__", {})
    if meta.get("format") != "keyest-policy":
        sys.exit(f"{path}: metadata format is {meta.get('format')!r}, not a keyest policy file")
    tensors = load_file(path)
    before = os.path.getsize(path)
    worst_abs, worst_name = 0.0, None
    for name, t in tensors.items():
        if t.dtype != np.float32:
            continue
        if not np.isfinite(t).all():
            sys.exit(f"{path}: tensor {name} holds NaN or infinity")
        peak = float(np.abs(t).max()) if t.size else 0.0
        if peak > F16_MAX:
            sys.exit(f"{path}: tensor {name} holds {peak:g}, beyond f16's {F16_MAX:g}")
        half = t.astype(np.float16)
        change = float(np.abs(half.astype(np.float32) - t).max()) if t.size else 0.0
        if change > worst_abs:
            worst_abs, worst_name = change, name
        tensors[name] = half
    tmp = out + ".tmp"
    save_file(tensors, tmp, metadata=meta)
    os.replace(tmp, out)
    print(
        f"{out}: {before:,} -> {os.path.getsize(out):,} bytes; "
        f"largest parameter change {worst_abs:.2e} ({worst_name})"
    )


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
