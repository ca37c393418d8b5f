#!/usr/bin/env python3
"""One evaluation's tracking trials, summarized by command direction and by randomized factor.

    python3 tools/eval_summary.py EVAL.json [EVAL.json ...] [--json OUT]

For each `keyest eval` file: falls and pooled planar RMS over all trials (with the binomial
standard error of the falls and a bootstrap one of the RMS), then per direction of the
command (forward: vx >= 0.2 m/s; backward: vx <= -0.2; lateral: |vx| < 0.2, where |vy|
carries the command), the share of falls in a trial's first 2 s, and (where the file
records each trial's sampled robot) falls binned by each factor's low and high third. Where
the file records each trial's settled velocity (its mean after the first 2 s), each direction
also gets its tracking gain: the least-squares slope of the velocity walked along the
commanded axis against the command (1: tracked, 0: stands still), over the trials upright
past 2 s. The protocol's commands have no yaw rate, so there is no yaw column. Then the falls
by the side the base's lateral CoM offset pushes the robot, in 5 cm bands of |y| (a
left-right symmetric policy falls alike on both sides). Last, the
falls by how far the robot's own CoM sits to the side: the base's lateral offset moves the
merged base (every link welded to it: 26 of the robot's 46 kg, read from the model's URDF)
with its payload, so the whole robot's CoM moves by (m_base + payload) / (m + payload) × |y|.
When several files were run with `keyest eval --paired-trials` on the same commands (every
trial's robot drawn from its own seed), each after the first is also compared with the first
trial by trial: the falls only one of the two had, and the difference of the fall fractions
with its paired standard error (which carries no robot-draw noise, so it is about half the
unpaired one). Standard library only.
"""

import json
import math
import os
import random
import sys
import xml.etree.ElementTree as ET

URDF = os.path.join(os.path.dirname(__file__), "..", "sim", "assets", "wukong4.urdf")


def base_and_total_mass_kg(urdf=URDF):
    """The merged base's mass (the root link and every link fixed to it) and the robot's."""
    root = ET.parse(urdf).getroot()
    mass = {}
    for link in root.findall("link"):
        m = link.find("inertial/mass")
        mass[link.get("name")] = float(m.get("value")) if m is not None else 0.0
    joints = [(j.find("parent").get("link"), j.find("child").get("link"), j.get("type"))
              for j in root.findall("joint")]
    children = {c for _, c, _ in joints}
    base = {n for n in mass if n not in children}
    grown = True
    while grown:
        grown = False
        for parent, child, kind in joints:
            if kind == "fixed" and parent in base and child not in base:
                base.add(child)
                grown = True
    return sum(mass[n] for n in base), sum(mass.values())


BASE_KG, ROBOT_KG = base_and_total_mass_kg()


def robot_com_y_shift_m(p):
    """How far sideways the whole robot's CoM sits from its nominal place, m."""
    payload = p["payload_kg"]
    return (BASE_KG + payload) / (ROBOT_KG + payload) * abs(p["base_com_offset_m"][1])


# Bands of the base's lateral CoM offset |y|, m, each split by the offset's sign.
SIDE_BANDS = [(0.10, 0.15), (0.05, 0.10), (0.0, 0.05)]

# Bins of the robot's lateral CoM shift, m.
SHIFT_BINS = [0.0, 0.02, 0.04, 0.06, 0.07, 0.08, 0.09, 0.11]

DIRECTIONS = {
    "forward": lambda vx, vy: vx >= 0.2,
    "backward": lambda vx, vy: vx <= -0.2,
    "lateral": lambda vx, vy: abs(vx) < 0.2,
}

# Factor name -> how to read it from a trial's params.
FACTORS = {
    "payload_kg": lambda p: p["payload_kg"],
    "friction": lambda p: p["friction"],
    "motor_strength": lambda p: p["motor_strength"],
    "com_x_m": lambda p: p["base_com_offset_m"][0],
    "abs_com_y_m": lambda p: abs(p["base_com_offset_m"][1]),
    "com_z_m": lambda p: p["base_com_offset_m"][2],
    "kp_factor": lambda p: p["kp_factor"],
    "latency_steps": lambda p: p["latency_steps"],
}


def pooled_rms(trials, dt=0.01):
    num = den = 0.0
    for t in trials:
        steps = round(t["upright_s"] / dt)
        num += t["rms_planar_m_s"] ** 2 * steps
        den += steps
    return math.sqrt(num / den) if den else float("nan")


def rms_standard_error(trials, resamples=200):
    """Bootstrap standard error of the pooled RMS over trials (fixed seed: reproducible)."""
    rng = random.Random(0)
    draws = [pooled_rms([rng.choice(trials) for _ in trials]) for _ in range(resamples)]
    mean = sum(draws) / len(draws)
    return math.sqrt(sum((d - mean) ** 2 for d in draws) / (len(draws) - 1))


def falls(trials):
    return sum(t["fell"] for t in trials) / len(trials) if trials else float("nan")


# Which command component a direction's gain reads.
AXIS = {"forward": 0, "backward": 0, "lateral": 1}


def tracking_gain(trials, axis):
    """Slope through 0 of the settled velocity on `axis` against the command on it."""
    pairs = [(t["command_m_s"][axis], t["settled_velocity_m_s"][axis])
             for t in trials if t.get("settled_velocity_m_s")]
    den = sum(c * c for c, _ in pairs)
    return sum(c * v for c, v in pairs) / den if den > 0 else float("nan")


def load(path):
    with open(path) as f:
        return json.load(f)


def summarize(path, d):
    trials = d["tracking"]["trials"]
    out = {
        "file": path,
        "policy_version": d.get("policy_version"),
        "trials": len(trials),
        "falls": falls(trials),
        "rms_planar_m_s": d["tracking"]["rms_planar_m_s"],
        "rms_standard_error_m_s": rms_standard_error(trials),
    }
    out["falls_standard_error"] = math.sqrt(out["falls"] * (1 - out["falls"]) / len(trials))
    for name, test in DIRECTIONS.items():
        sel = [t for t in trials if test(*t["command_m_s"])]
        out[name] = {"trials": len(sel), "falls": falls(sel), "rms_planar_m_s": pooled_rms(sel),
                     "tracking_gain": tracking_gain(sel, AXIS[name])}
    fell = [t for t in trials if t["fell"]]
    out["falls_in_first_2s"] = (
        sum(t["upright_s"] <= 2.0 for t in fell) / len(fell) if fell else 0.0
    )
    with_params = [t for t in trials if t.get("params")]
    if with_params:
        by = {}
        for name, read in FACTORS.items():
            vals = sorted(read(t["params"]) for t in with_params)
            lo, hi = vals[len(vals) // 3], vals[2 * len(vals) // 3]
            low = [t for t in with_params if read(t["params"]) <= lo]
            high = [t for t in with_params if read(t["params"]) >= hi]
            by[name] = {"low_third_falls": falls(low), "high_third_falls": falls(high)}
        out["falls_by_factor"] = by
        shifts = []
        for lo, hi in zip(SHIFT_BINS, SHIFT_BINS[1:]):
            sel = [t for t in with_params if lo <= robot_com_y_shift_m(t["params"]) < hi]
            early = [t for t in sel if t["fell"] and t["upright_s"] <= 2.0]
            shifts.append({"from_m": lo, "to_m": hi, "trials": len(sel), "falls": falls(sel),
                           "falls_in_first_2s": len(early) / len(sel) if sel else float("nan")})
        out["falls_by_robot_com_y_shift"] = shifts
        sides = []
        for lo, hi in SIDE_BANDS:
            band = [t for t in with_params if lo <= abs(t["params"]["base_com_offset_m"][1]) <= hi]
            neg = [t for t in band if t["params"]["base_com_offset_m"][1] < 0]
            pos = [t for t in band if t["params"]["base_com_offset_m"][1] >= 0]
            sides.append({"from_m": lo, "to_m": hi, "minus_y_trials": len(neg),
                          "minus_y_falls": falls(neg), "plus_y_trials": len(pos),
                          "plus_y_falls": falls(pos)})
        out["falls_by_com_y_side"] = sides
    return out


def paired_difference(base, other):
    """Trial-by-trial comparison of two paired evaluations (path and loaded file each), or None
    where they are not paired on the same commands and robots."""
    if not all(d.get("config", {}).get("paired_trials") for _, d in (base, other)):
        return None
    (base_path, a), (other_path, b) = [(p, d["tracking"]["trials"]) for p, d in (base, other)]
    if len(a) != len(b) or any(x["command_m_s"] != y["command_m_s"] or x.get("params") != y.get("params")
                               for x, y in zip(a, b)):
        return None
    n = len(a)
    only_base = sum(1 for x, y in zip(a, b) if x["fell"] and not y["fell"])
    only_other = sum(1 for x, y in zip(a, b) if y["fell"] and not x["fell"])
    diff = (only_other - only_base) / n
    # Standard error of a difference of paired proportions (discordant pairs).
    se = math.sqrt(max(0.0, (only_base + only_other) / n - diff ** 2) / n)
    return {"base": base_path, "other": other_path, "trials": n, "falls_only_base": only_base,
            "falls_only_other": only_other, "falls_difference": diff, "falls_difference_standard_error": se}


def main(argv):
    json_out = None
    if "--json" in argv:
        i = argv.index("--json")
        json_out = argv[i + 1]
        argv = argv[:i] + argv[i + 2 :]
    if not argv:
        sys.exit(__doc__)
    files = [(p, load(p)) for p in argv]
    rows = [summarize(p, d) for p, d in files]
    print("| file | falls ± s.e. | RMS ± s.e. | fwd falls / RMS | back falls / RMS | lateral falls / RMS | falls in first 2 s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        cells = [f"{r[k]['falls']:.0%} / {r[k]['rms_planar_m_s']:.3f}" for k in DIRECTIONS]
        print(
            f"| {r['file']} | {r['falls']:.1%} ± {r['falls_standard_error']:.1%} | "
            f"{r['rms_planar_m_s']:.3f} ± {r['rms_standard_error_m_s']:.3f} | "
            + " | ".join(cells)
            + f" | {r['falls_in_first_2s']:.0%} |"
        )
    if any(r["forward"]["tracking_gain"] == r["forward"]["tracking_gain"] for r in rows):
        print("\ntracking gain (settled velocity along the command / command; 1 tracks, 0 stands):")
        for r in rows:
            print(f"  {r['file']}: " + ", ".join(f"{k} {r[k]['tracking_gain']:.2f}" for k in DIRECTIONS))
    for r in rows:
        if "falls_by_factor" in r:
            print(f"\n{r['file']}: falls in the low / high third of each factor")
            for name, v in r["falls_by_factor"].items():
                print(f"  {name:15s} {v['low_third_falls']:.0%} / {v['high_third_falls']:.0%}")
        if "falls_by_robot_com_y_shift" in r:
            print(f"\n{r['file']}: falls by the robot's lateral CoM shift "
                  f"(base {BASE_KG:.2f} of {ROBOT_KG:.2f} kg)")
            print("| shift m | trials | falls | falls in the first 2 s |")
            print("|---|---|---|---|")
            for b in r["falls_by_robot_com_y_shift"]:
                print(f"| {b['from_m']:.2f}–{b['to_m']:.2f} | {b['trials']} | {b['falls']:.0%} | "
                      f"{b['falls_in_first_2s']:.0%} |")
    side_rows = [r for r in rows if "falls_by_com_y_side" in r]
    if side_rows:
        print("\nfalls by the side the base's CoM offset pushes the robot (|y| band, -y / +y):")
        print("| file | " + " | ".join(f"{lo * 100:.0f}–{hi * 100:.0f} cm −y / +y" for lo, hi in SIDE_BANDS) + " |")
        print("|---|" + "---|" * len(SIDE_BANDS))
        for r in side_rows:
            print(f"| {r['file']} | " + " | ".join(
                f"{b['minus_y_falls']:.0%} / {b['plus_y_falls']:.0%}" for b in r["falls_by_com_y_side"]) + " |")
    pairs = [p for p in (paired_difference(files[0], o) for o in files[1:]) if p]
    if pairs:
        print(f"\npaired with {argv[0]} (the same robot in every trial):")
        print("| file | falls only there | falls only in the first | difference ± paired s.e. |")
        print("|---|---|---|---|")
        for p in pairs:
            print(f"| {p['other']} | {p['falls_only_other']} | {p['falls_only_base']} | "
                  f"{p['falls_difference']:+.1%} ± {p['falls_difference_standard_error']:.1%} |")
    if json_out:
        with open(json_out, "w") as f:
            json.dump({"evaluations": rows, "paired": pairs} if pairs else rows, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1:])
