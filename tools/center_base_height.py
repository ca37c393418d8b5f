#!/usr/bin/env python3
"""Moves a policy trained with the uncentred base-height field onto the centred one, exactly.

The privileged base height is now (height − 0.71 m) × 30 instead of height × 30
(proto/src/layout.rs, BASE_HEIGHT_REFERENCE_M). A policy file from before keeps acting the same
after three shifts that cancel the change:
- the critic's running mean of that feature moves by −0.71 × 30 (its normalized input is unchanged);
- for variants that estimate the base height (FullEst, IrrEst) the encoder's output bias for it
  moves by the same amount, and the backbone's first bias absorbs the shift of its input.

Usage: python tools/center_base_height.py POLICY.safetensors [OUT.safetensors]
(in place when OUT is left out). Needs `pip install safetensors numpy`.
"""
import json
import sys

import numpy as np
from safetensors.numpy import load_file, save_file

REFERENCE_M = 0.71
SCALE = 30.0
SHIFT = REFERENCE_M * SCALE
BASE_HEIGHT_INDEX = 3  # privileged layout: base_lin_vel 3, then base_height
FRAME_DIM = 49
# Estimate sizes in the encoder's output order.
ESTIMATES = {
    "EstNet": [("base_lin_vel", 3)],
    "Key1": [("base_lin_vel", 3)],
    "Key2": [("base_lin_vel", 3), ("foot_heightmap", 18)],
    "FullEst": [("base_lin_vel", 3), ("foot_heightmap", 18), ("base_height", 1)],
    "IrrEst": [("base_height", 1)],
    "Implicit": [],
}


def main(src, dst):
    with open(src, "rb") as f:
        n = int.from_bytes(f.read(8), "little")
        meta = json.loads(f.read(n)).get("__metadata__", {})
    if meta.get("base_height_reference_m"):
        sys.exit(f"{src}: already centred (base_height_reference_m = {meta['base_height_reference_m']})")
    t = load_file(src)
    variant = meta["variant"]
    t["normalizer.privileged.mean"][BASE_HEIGHT_INDEX] -= SHIFT
    offset = 0
    for name, dim in ESTIMATES[variant]:
        if name == "base_height":
            t[last_bias(t, "encoder")][offset] -= SHIFT
            latent = 0 if variant == "EstNet" else json.loads(meta["network"])["latent_dim"]
            column = FRAME_DIM + latent + offset
            w = t["backbone.0.weight"]
            t["backbone.0.bias"] += (w[:, column] * SHIFT).astype(np.float32)
        offset += dim
    meta["base_height_reference_m"] = str(REFERENCE_M)
    save_file(t, dst, metadata=meta)
    print(f"{dst}: {variant}, base height centred on {REFERENCE_M} m")


def last_bias(t, prefix):
    layers = sorted(int(k.split(".")[1]) for k in t if k.startswith(prefix + ".") and k.endswith(".bias"))
    return f"{prefix}.{layers[-1]}.bias"


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[-1])
