"""Reads a keyest weights file with Python's safetensors: plain tensors plus metadata."""
import json
import sys

from safetensors import safe_open

path = sys.argv[1]
with safe_open(path, framework="numpy") as f:
    meta = f.metadata()
    assert meta["format"] == "keyest-policy", meta
    assert meta["variant"] == "Key2", meta
    net = json.loads(meta["network"])
    names = list(f.keys())
    w0 = f.get_tensor("encoder.0.weight")
    assert w0.shape == (net["encoder_hidden"][0], 50 * 49), w0.shape
    assert f.get_tensor("backbone.%d.weight" % len(net["backbone_hidden"])).shape[0] == 12
    assert f.get_tensor("normalizer.frame.mean").shape == (49,)
print(f"python safetensors read {len(names)} tensors, variant {meta['variant']}, format {meta['format_version']}")
