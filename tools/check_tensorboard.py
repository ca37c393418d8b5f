#!/usr/bin/env python3
"""Reads a run directory's TensorBoard event files with TensorBoard's own reader and checks
every iteration's scalars against the run's metrics.jsonl.

    python3 tools/check_tensorboard.py RUN_DIR

Needs `pip install tensorboard`. Exits non-zero naming the first tag or step that is missing or
differs (beyond float32 rounding).
"""

import json
import math
import os
import sys

from tensorboard.backend.event_processing import event_accumulator


def expected(row):
    """The tags keyest writes for one metrics.jsonl row (learner/src/metrics.rs, `scalars`)."""
    u = row["update"]
    out = {
        "episode/mean_return": row["mean_return"],
        "episode/length_s": row["mean_episode_length_s"],
        "episode/timeout_fraction": row["timeout_fraction"],
        "tracking/rms_lin_vel_error_m_s": row["rms_lin_vel_error_m_s"],
        "update/surrogate": u["surrogate"],
        "update/value_loss": u["value"],
        "update/approx_kl": u["approx_kl"],
        "update/learning_rate": u["learning_rate"],
        "update/grad_norm": u["grad_norm"],
        "update/action_std": u["action_std"],
        "throughput/collection_samples_per_s": row["collection_samples_per_s"],
        "curriculum/randomization_scale": row["randomization_scale"],
        "curriculum/command_scale": row["command_scale"],
    }
    if "behaviour_kl" in row:
        out["update/behaviour_kl"] = row["behaviour_kl"]
    for name, value in row["reward_terms"]:
        out[f"reward/{name}"] = value
    return out


def main(run_dir):
    rows = [json.loads(l) for l in open(os.path.join(run_dir, "metrics.jsonl")) if l.strip()]
    if not rows:
        sys.exit(f"{run_dir}/metrics.jsonl holds no iterations")
    files = [f for f in os.listdir(run_dir) if "tfevents" in f]
    if not files:
        sys.exit(f"{run_dir} holds no TensorBoard event file")
    acc = event_accumulator.EventAccumulator(run_dir, size_guidance={event_accumulator.SCALARS: 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    checked = 0
    for row in rows:
        for tag, want in expected(row).items():
            if tag not in tags:
                sys.exit(f"tag {tag} missing from the event files (have {sorted(tags)[:8]}...)")
            got = {e.step: e.value for e in acc.Scalars(tag)}
            step = row["iteration"]
            if step not in got:
                sys.exit(f"{tag}: no value at iteration {step}")
            if not math.isclose(got[step], want, rel_tol=1e-6, abs_tol=1e-30):
                sys.exit(f"{tag} at iteration {step}: event file {got[step]}, metrics.jsonl {want}")
            checked += 1
    print(f"{run_dir}: {len(files)} event file(s), {len(tags)} tags; {checked} values of "
          f"{len(rows)} iterations match metrics.jsonl")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
