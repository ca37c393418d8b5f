"""Where the cores go in `keyest up`: CPU seconds per role, and per sample.

Runs `keyest up --no-robot` (2 workers × 32 envs, 3,072-sample iterations, flat ground) for
--iterations iterations and, when the metrics row two before the last appears, reads every
thread's user + system time from /proc/<pid>/task/*/stat, grouped by thread name: the
workers' pools (`worker-N-K`), the learner's pool (`learner-K`), and the rest (Zenoh, main).
Prints the seconds per group, the share of the cores busy, and milliseconds of a core per
sample for workers and learner.

Usage: python3 bench/cpu_split.py [--iterations N] [--binary PATH] [--sim-config PATH]
"""
import argparse, os, re, subprocess, tempfile, time

ap = argparse.ArgumentParser()
ap.add_argument("--iterations", type=int, default=40)
ap.add_argument("--binary", default="target/release/keyest")
ap.add_argument("--sim-config", help="simulator config (e.g. one that sets physics.backend)")
a = ap.parse_args()
tick = os.sysconf("SC_CLK_TCK")
row = re.compile(r"^\s*(\d+)\s+-?\d")
runs = tempfile.mkdtemp(prefix="keyest-cpu-split-")
cmd = [a.binary, "up", "--no-robot", "--iterations", str(a.iterations), "--run", "split",
       "--port", "7591", "--runs-dir", runs]
if a.sim_config:
    cmd += ["--sim-config", a.sim_config]
p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
t0 = time.monotonic()
groups, first = None, None
for line in p.stdout:
    m = row.match(line)
    if not m:
        continue
    it = int(m.group(1))
    if first is None:
        first = it
    if it == a.iterations - 2:
        groups = {"workers": 0.0, "learner": 0.0, "other": 0.0}
        for tid in os.listdir(f"/proc/{p.pid}/task"):
            try:
                stat = open(f"/proc/{p.pid}/task/{tid}/stat").read()
            except OSError:
                continue
            name = stat[stat.index("(") + 1:stat.rindex(")")]
            fields = stat[stat.rindex(")") + 2:].split()
            secs = (int(fields[11]) + int(fields[12])) / tick
            key = "workers" if name.startswith("worker-") else "learner" if name.startswith("learner-") else "other"
            groups[key] += secs
        wall = time.monotonic() - t0
p.wait()
samples = (a.iterations - 1) * 3072
total = sum(groups.values())
print(f"{a.iterations} iterations, {wall:.1f} s wall to iteration {a.iterations - 2}, {os.cpu_count()} cores")
for k, v in groups.items():
    print(f"{k}: {v:.1f} s of CPU ({v / total * 100:.0f} %)")
print(f"cores busy on average: {total / wall:.2f}")
print(f"per sample: workers {groups['workers'] / samples * 1e3:.3f} ms, learner {groups['learner'] / samples * 1e3:.3f} ms of a core")
