"""Checks an actor exported by `keyest export` against keyest's own outputs.

Loads the ONNX model with onnxruntime, runs it on the reference histories `keyest export
--reference` wrote, and compares `action_mean` (and `estimates`, when the variant has them)
with keyest's values. Exits non-zero when a difference reaches the bound: absolute for the
action means; for the estimates relative to max(1, |value|), since the heightmap and height
estimates are scaled by 30 and float32 sums of that size differ by ~1e-7 of their magnitude.
Usage: python3 tools/check_onnx.py MODEL.onnx REFERENCE.json [--max-abs 1e-5]
(needs onnxruntime and numpy from PyPI)
"""
import argparse, json, sys

import numpy as np
import onnxruntime as ort

ap = argparse.ArgumentParser()
ap.add_argument("model")
ap.add_argument("reference")
ap.add_argument("--max-abs", type=float, default=1e-5)
a = ap.parse_args()
ref = json.load(open(a.reference))
n = ref["samples"]
history = np.asarray(ref["history"], dtype=np.float32).reshape(n, -1)
sess = ort.InferenceSession(a.model, providers=["CPUExecutionProvider"])
meta = sess.get_modelmeta().custom_metadata_map
for key in ("keyest.frame_layout", "keyest.control"):
    assert key in meta, f"{a.model}: no {key} metadata (how to drive the model)"
layout = json.loads(meta["keyest.frame_layout"])
assert layout["frame_dim"] * layout["history_frames"] == sess.get_inputs()[0].shape[1], layout
print(f"metadata: control constants and frame layout ({len(layout['obs'])} observation fields, "
      f"{len(layout['command'])} command fields, {layout['history_frames']} frames)")
names = [o.name for o in sess.get_outputs()]
out = dict(zip(names, sess.run(names, {"history": history})))
worst = 0.0
for name in ("action_mean", "estimates"):
    want = np.asarray(ref[name], dtype=np.float32)
    if want.size == 0:
        assert name not in out or out[name].size == 0, f"{name}: unexpected output"
        continue
    got = out[name].reshape(-1)
    assert got.shape == want.shape, f"{name}: shape {got.shape}, keyest {want.shape}"
    diff = float(np.max(np.abs(got - want)))
    rel = float(np.max(np.abs(got - want) / np.maximum(1.0, np.abs(want))))
    worst = max(worst, diff if name == "action_mean" else rel)
    print(f"{name}: {n} samples, max |onnxruntime - keyest| = {diff:.2e} "
          f"(relative to max(1, |keyest|): {rel:.2e}; largest |value| {float(np.max(np.abs(want))):.1f})")
if worst >= a.max_abs:
    sys.exit(f"FAIL: max difference {worst:.2e} >= {a.max_abs:g}")
print(f"ok: below {a.max_abs:g}")
