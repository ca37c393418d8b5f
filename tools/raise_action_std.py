#!/usr/bin/env python3
"""Raises a policy's action noise to at least MIN_STD per joint, in place, before a resume.

A converged policy's exploration noise is what PPO can learn a new skill from, and Adam moves
log σ by at most about the learning rate a step: at 10⁻⁴ and 16 steps an iteration, doubling σ
takes hundreds of iterations, so an entropy bonus cannot reopen it within an A/B's budget.
Every other tensor (and the file's metadata) is kept as it is; the file is replaced atomically.

Usage: python tools/raise_action_std.py POLICY.safetensors MIN_STD [JOINTS]
JOINTS: comma-separated action indices (default all 12; the action order is right leg then
left, each Hip_Z, Hip_X, Hip_Y, Knee, Ankle_Y, Ankle_X: 0,1,5,6,7,11 are the joints that step
sideways). Raising the sagittal joints' σ to 0.3 made every robot fall within ~1.5 s.
Prints σ per joint before and after. Needs `pip install safetensors numpy`.
"""
import json
import math
import os
import sys

import numpy as np
from safetensors.numpy import load_file, save_file


def main(path, min_std, joints):
    if not (math.isfinite(min_std) and min_std > 0):
        sys.exit(f"MIN_STD = {min_std} must be finite and > 0")
    with open(path, "rb") as f:
        n = int.from_bytes(f.read(8), "little")
        meta = json.loads(f.read(n)).get("__metadata__", {})
    tensors = load_file(path)
    if "log_std" not in tensors:
        sys.exit(f"{path} holds no log_std tensor: not a keyest policy file")
    log_std = tensors["log_std"].copy()
    before = np.exp(log_std)
    if any(not 0 <= j < log_std.size for j in joints):
        sys.exit(f"JOINTS {joints} must be action indices in 0..{log_std.size - 1}")
    for j in joints:
        log_std[j] = max(log_std[j], np.float32(math.log(min_std)))
    tensors["log_std"] = log_std
    tmp = path + ".tmp"
    save_file(tensors, tmp, metadata=meta)
    os.replace(tmp, path)
    print("std before", np.round(before, 3).tolist())
    print("std after ", np.round(np.exp(tensors["log_std"]), 3).tolist())


if __name__ == "__main__":
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    picked = [int(j) for j in sys.argv[3].split(",")] if len(sys.argv) == 4 else list(range(12))
    main(sys.argv[1], float(sys.argv[2]), picked)
