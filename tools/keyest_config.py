"""keyest's TOML configs from Python, standard library only: a file with its `extends` chain
merged (the base's tables, then the file's, key by key at every depth), as keyest reads them.

    python3 tools/keyest_config.py CONFIG.toml ppo.num_envs ppo.steps_per_env   # prints each value
"""
import os
import sys
import tomllib


def overlay(base, over):
    """Sets `over`'s values on `base`: tables merge key by key, anything else is replaced."""
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            overlay(base[k], v)
        else:
            base[k] = v
    return base


def load_config(path):
    """A TOML config with its `extends` chain merged (the later file's values win)."""
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    base = doc.pop("extends", None)
    if base is None:
        return doc
    return overlay(load_config(os.path.join(os.path.dirname(path), base)), doc)


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    cfg = load_config(sys.argv[1])
    for dotted in sys.argv[2:]:
        v = cfg
        for part in dotted.split("."):
            v = v[part]
        print(v)
