"""Learning curves of a keyest run: mean return, episode length, velocity tracking error and
estimate errors over iterations, from runs/<name>/metrics.jsonl, as one PNG.

Usage: python tools/plot_learning.py runs/<name>/metrics.jsonl out.png  (needs matplotlib)
"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
it = [r["iteration"] for r in rows]
fig, ax = plt.subplots(2, 2, figsize=(11, 7))
ax[0, 0].plot(it, [r["mean_return"] for r in rows])
ax[0, 0].set_title("mean episode return (last 100 episodes)")
ax[0, 1].plot(it, [r["mean_episode_length_s"] for r in rows], label="episode length, s")
ax[0, 1].plot(it, [20 * r["timeout_fraction"] for r in rows], label="time-out fraction × 20")
ax[0, 1].set_title("episode length (20 s = time-out)")
ax[0, 1].legend()
ax[1, 0].plot(it, [r["rms_lin_vel_error_m_s"] for r in rows])
ax[1, 0].axhline(0.35, color="gray", linestyle="--", label="target 0.35 m/s (the paper's robot, flat)")
ax[1, 0].set_title("RMS planar velocity tracking error, m/s")
ax[1, 0].legend()
names = [n for n, _ in rows[-1]["estimate_rms"]]
for k, n in enumerate(names):
    ax[1, 1].plot(it, [r["estimate_rms"][k][1] for r in rows], label=n + (" (m/s)" if "vel" in n else " (m)"))
ax[1, 1].set_title("estimate RMS error vs privileged truth")
ax[1, 1].legend()
for a in ax.flat:
    a.set_xlabel("iteration")
    a.grid(alpha=0.3)
fig.tight_layout()
fig.savefig(sys.argv[2], dpi=90)
print(f"wrote {sys.argv[2]} ({len(rows)} iterations)")
