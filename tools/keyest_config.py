"""keyest's TOML configs from Python, standard library only: a file with its `extends` chain
merged (the base's tables, then the file's, table by table), as keyest reads them.

    python3 tools/keyest_config.py CONFIG.toml ppo.num_envs ppo.steps_per_env   # prints each value
"""
import os
import sys
import tomllib


def load_config(path):
    """A TOML config with its `extends` chain merged (the later file's tables win)."""
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    base = doc.pop("extends", None)
    if base is None:
        return doc
    merged = load_config(os.path.join(os.path.dirname(path), base))
    for k, v in doc.items():
        merged[k] = {**merged.get(k, {}), **v} if isinstance(v, dict) else v
    return merged


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    cfg = load_config(sys.argv[1])
    for dotted in sys.argv[2:]:
        v = cfg
        for part in dotted.split("."):
            v = v[part]
        print(v)
