"""Figures of a keyest comparison (`keyest compare --out DIR`), like the paper's:

- DIR/fig-rewards.png   reward curves of the variants, mean over seeds with the seeds' range (Fig. 4)
- DIR/fig-saliency.png  relative importance of the estimates: pie of the means, box plot of the
                        per-sample values (Fig. 3), from the FullEst runs' saliency
- DIR/fig-tracking.png  per-command velocity error and per-trial orientation error (x10) per
                        variant, and the template trajectory with the measured velocity band (Fig. 5)
- DIR/fig-terrains.png  the robot on each evaluation strip (side view, at trial 0's farthest point)

Usage: python tools/plot_results.py DIR [OUT_DIR]   (needs matplotlib and numpy)
"""
import glob
import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

ORDER = ["EstNet", "Key1", "Key2", "FullEst", "IrrEst", "Implicit"]
COLORS = dict(zip(ORDER, plt.cm.tab10.colors))


def load_runs(root):
    runs = {}
    for d in sorted(glob.glob(os.path.join(root, "runs", "*-seed*"))):
        variant, seed = os.path.basename(d).rsplit("-seed", 1)
        metrics = [json.loads(l) for l in open(os.path.join(d, "metrics.jsonl")) if l.strip()]
        ev = os.path.join(d, "eval.json")
        runs.setdefault(variant, []).append(
            {
                "seed": int(seed),
                "metrics": metrics,
                "eval": json.load(open(ev)) if os.path.exists(ev) else None,
            }
        )
    return {v: runs[v] for v in ORDER if v in runs}


def smooth(y, k=5):
    y = np.asarray(y, dtype=float)
    if len(y) < k:
        return y
    return np.convolve(np.pad(y, (k // 2, k - 1 - k // 2), mode="edge"), np.ones(k) / k, "valid")


def rewards(runs, out):
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for v, rs in runs.items():
        n = min(len(r["metrics"]) for r in rs)
        it = np.array([m["iteration"] for m in rs[0]["metrics"][:n]])
        y = np.array([smooth([m["mean_return"] for m in r["metrics"][:n]]) for r in rs])
        ax.plot(it, y.mean(0), color=COLORS[v], label=f"{v} ({len(rs)} seeds)")
        ax.fill_between(it, y.min(0), y.max(0), color=COLORS[v], alpha=0.2)
    ax.set_xlabel("iteration")
    ax.set_ylabel("mean episode return")
    ax.set_title("Reward of the variants: mean over seeds, shaded range")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def saliency(root, out):
    files = sorted(glob.glob(os.path.join(root, "saliency-*.json")))
    if not files:
        return False
    reports = [json.load(open(f))["report"] for f in files]
    groups = reports[0]["groups"]
    est = [k for k, g in enumerate(groups) if g["estimate"]]
    names = [groups[k]["name"] for k in est]
    allg = [g["name"] for g in groups]
    rows = [("importance", "zero baseline (the paper's)"), ("importance_nominal", "nominal standing baseline")]
    rows = [(key, label) for key, label in rows if all(r.get(key) for r in reports)]
    fig, ax = plt.subplots(len(rows), 3, figsize=(16, 4.8 * len(rows)), squeeze=False)
    for row, (key, label) in enumerate(rows):
        imp = [r[key] for r in reports]
        means = np.array([[i["relative_estimates"][k] for k in est] for i in imp]).mean(0)
        samples = [np.concatenate([i["per_sample_estimates"][k] for i in imp]) for k in est]
        a = ax[row]
        a[0].pie(np.maximum(means, 1e-9), labels=[f"{n}\n{m:.3f}" for n, m in zip(names, means)], startangle=90)
        a[0].set_title(f"(A) mean relative importance of the estimates\n{label}, {len(reports)} FullEst policies")
        a[1].boxplot(samples, whis=(2.5, 97.5), showfliers=False)
        a[1].set_xticks(range(1, len(names) + 1), names, rotation=20)
        a[1].set_ylabel("relative importance per sample")
        a[1].set_title(f"(B) per-sample relative importance, {label}\n(box 25-75 %, whiskers 2.5-97.5 %)")
        rel = np.array([i["relative"] for i in imp]).mean(0)
        a[2].barh(allg, rel, color=["C1" if g["estimate"] else "C0" for g in groups])
        a[2].invert_yaxis()
        a[2].set_xlabel("relative importance over all inputs")
        a[2].set_title(f"(C) all input groups (orange: estimates)\\n{label}")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    return True


def tracking(runs, out):
    fig, ax = plt.subplots(1, 2, figsize=(15, 4.8))
    names, vel, ori = [], [], []
    for v, rs in runs.items():
        evs = [r["eval"] for r in rs if r["eval"]]
        if not evs:
            continue
        names.append(v)
        vel.append(np.concatenate([[t["rms_planar_m_s"] for t in e["tracking"]["trials"]] for e in evs]))
        ori.append(10 * np.concatenate([e["template"].get("rms_orientation_per_trial", [e["template"]["rms_orientation"]]) for e in evs]))
    pos = np.arange(len(names))
    b1 = ax[0].boxplot(vel, positions=pos * 3, whis=(2.5, 97.5), showfliers=False, patch_artist=True)
    b2 = ax[0].boxplot(ori, positions=pos * 3 + 1, whis=(2.5, 97.5), showfliers=False, patch_artist=True)
    for b in b1["boxes"]:
        b.set_facecolor("C0")
    for b in b2["boxes"]:
        b.set_facecolor("C1")
    ax[0].set_xticks(pos * 3 + 0.5, names)
    ax[0].legend([b1["boxes"][0], b2["boxes"][0]], ["velocity error per command, m/s", "orientation error per trial x10"])
    ax[0].set_title("(A) tracking errors in simulation (box 25-75 %, whiskers 2.5-97.5 %)")
    first = None
    for v, rs in runs.items():
        evs = [r["eval"] for r in rs if r["eval"]]
        if not evs:
            continue
        t = np.array(evs[0]["template"]["t_s"])
        if first is None:
            first = t
            cmd = np.array(evs[0]["template"]["command_m_s"])[:, 0]
        n = len(first)
        m = np.array(
            [[np.nan if x is None else x for x in (tr + [None] * n)[:n]] for e in evs for tr in e["template"]["measured_x_m_s"]],
            dtype=float,
        )
        if np.all(np.isnan(m)):
            continue
        with np.errstate(all="ignore"):
            mean = np.nanmean(m, 0)
            lo, hi = np.nanmin(m, 0), np.nanmax(m, 0)
        ax[1].plot(first, mean, color=COLORS[v], label=v)
        ax[1].fill_between(first, lo, hi, color=COLORS[v], alpha=0.15)
    if first is not None:
        ax[1].plot(first, cmd, "k--", label="command")
    ax[1].set_xlabel("time, s")
    ax[1].set_ylabel("sagittal velocity, m/s")
    ax[1].set_title("(B) template command and measured velocity (mean, range over trials while upright)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


CHAINS = [["SACRUM", f"ILIUM_{s}", f"ISCHIUM_{s}", f"THIGH_{s}", f"SHANK_{s}", f"ASTRAGALUS_{s}", f"FOOT_{s}"] for s in "RL"]


def terrains(runs, out):
    pick = None
    for v in ["Key2"] + list(runs):
        for r in runs.get(v, []):
            if r["eval"]:
                pick = (v, r)
                break
        if pick:
            break
    if not pick:
        return
    v, r = pick
    trav = r["eval"]["traversal"]
    fig, ax = plt.subplots(len(trav), 1, figsize=(12, 2.6 * len(trav)))
    for a, t in zip(ax, trav):
        s = t["snapshot"]
        prof = np.array(s["profile_m"])
        ox = s["strip_origin_m"][0]
        a.fill_between(prof[:, 0], prof[:, 1], prof[:, 1].min() - 0.2, color="0.8")
        a.plot(prof[:, 0], prof[:, 1], color="0.4")
        pos = {l["name"]: np.array(l["position_m"]) for l in s["links"]}
        for chain in CHAINS:
            pts = np.array([pos[n] for n in chain if n in pos])
            if len(pts):
                a.plot(pts[:, 0] - ox, pts[:, 2], "o-", color=COLORS.get(v, "C0"), ms=3)
        if "SACRUM" in pos:
            base, up = pos["SACRUM"], np.array(s["base_up"])
            top = base + 0.55 * up
            a.plot([base[0] - ox, top[0] - ox], [base[2], top[2]], "-", lw=4, color=COLORS.get(v, "C0"))
        a.axvline(12.0, color="g", ls=":", label="goal")
        a.set_aspect("equal")
        a.set_xlim(0, 16)
        a.set_title(f"{t['terrain']}: {v} seed {r['seed']}, success {t['success_rate']:.2f}", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main():
    root = sys.argv[1]
    out = sys.argv[2] if len(sys.argv) > 2 else root
    os.makedirs(out, exist_ok=True)
    runs = load_runs(root)
    rewards(runs, os.path.join(out, "fig-rewards.png"))
    saliency(root, os.path.join(out, "fig-saliency.png"))
    tracking(runs, os.path.join(out, "fig-tracking.png"))
    terrains(runs, os.path.join(out, "fig-terrains.png"))
    print("figures in", out)


if __name__ == "__main__":
    main()
