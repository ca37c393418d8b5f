"""Overlay the learning curves of several keyest runs over iterations: mean return, episode
length, time-out fraction, velocity tracking error, velocity-estimate error and the
curricula's scales (randomization solid, commands dashed; 1 in runs without them).

Usage: python tools/plot_runs.py [--smooth N] out.png LABEL=runs/<name>/metrics.jsonl[@SAMPLES] ...
(needs matplotlib). `--smooth N` plots each curve's mean over its last N rows (the scales stay
as they are): a run's rows swing from iteration to iteration, and a thinned file aliases them.
A spec ending in `@SAMPLES` (the run's samples per iteration) puts that run on an axis of
samples spent since its first row, in millions, so runs of other batch sizes compare at equal
samples; the last panel then shows the KL-adaptive learning rate instead of the scales.
"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

args = sys.argv[1:]
smooth = 1
if args[:1] == ["--smooth"]:
    smooth, args = int(args[1]), args[2:]
    if smooth < 1:
        sys.exit("--smooth takes a number of rows, 1 or more")
out, specs = args[0], args[1:]


def rolling(values):
    """Mean over the last `smooth` values (fewer at the start)."""
    windows = (values[max(0, i + 1 - smooth) : i + 1] for i in range(len(values)))
    return [sum(w) / len(w) for w in windows]


fig, ax = plt.subplots(2, 3, figsize=(15, 7))
by_samples = any("@" in s for s in specs)
for spec in specs:
    label, path = spec.split("=", 1)
    path, _, per_iteration = path.partition("@")
    rows = [json.loads(l) for l in open(path) if l.strip()]
    first = rows[0]["iteration"] - 1 if rows else 0
    # Right after a start or a resume no episode has ended yet: the window's means are empty.
    rows = [r for r in rows if r["mean_episode_length_s"] > 0]
    if by_samples:
        if not per_iteration:
            sys.exit(f"{spec}: give every run's samples per iteration (LABEL=PATH@SAMPLES)")
        it = [(r["iteration"] - first) * int(per_iteration) / 1e6 for r in rows]
    else:
        it = [r["iteration"] for r in rows]
    est = [dict(r["estimate_rms"]).get("base_lin_vel", float("nan")) for r in rows]
    ax[0, 0].plot(it, rolling([r["mean_return"] for r in rows]), label=label)
    ax[0, 1].plot(it, rolling([r["mean_episode_length_s"] for r in rows]), label=label)
    ax[0, 2].plot(it, rolling([r["timeout_fraction"] for r in rows]), label=label)
    ax[1, 0].plot(it, rolling([r["rms_lin_vel_error_m_s"] for r in rows]), label=label)
    ax[1, 1].plot(it, rolling(est), label=label)
    if by_samples:
        ax[1, 2].plot(it, [r["update"]["mean_learning_rate"] for r in rows], label=label)
        ax[1, 2].set_yscale("log")
        continue
    line = ax[1, 2].plot(it, [r.get("randomization_scale", 1.0) for r in rows], label=label + " DR")
    ax[1, 2].plot(
        it,
        [r.get("command_scale", 1.0) for r in rows],
        "--",
        color=line[0].get_color(),
        label=label + " cmd",
    )
for a, title in zip(
    ax.flat,
    [
        "mean episode return",
        "episode length, s",
        "time-out fraction",
        "RMS velocity tracking error, m/s",
        "velocity estimate RMS, m/s",
        "KL-adaptive learning rate" if by_samples else "curriculum scales (DR solid, commands dashed)",
    ],
):
    a.set_title(title)
    a.set_xlabel("samples since the start, millions" if by_samples else "iteration")
    a.legend(fontsize=8)
fig.tight_layout()
fig.savefig(out, dpi=100)
