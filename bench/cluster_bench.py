"""Cluster throughput against the one-process trainer, on this machine, in one run.

Runs (1) `keyest train` with 64 envs, (2) `keyest up` with 1 worker × 64 envs, (3) `keyest up`
with 2 workers × 32 envs: the same 3,072-sample iterations of the CPU preset on flat ground.
Throughput is timed from the first iteration row to the last (start-up excluded), as samples
per second of wall time. Prints a Markdown table with the ratios to the one-process trainer.
Usage: python3 bench/cluster_bench.py [ITERATIONS]
"""
import re, subprocess, sys, tempfile, time

iters = int(sys.argv[1]) if len(sys.argv) > 1 else 12
subprocess.run(["cargo", "build", "--release", "-q", "-p", "keyest"], check=True)
runs = tempfile.mkdtemp(prefix="keyest-cluster-bench-")
row = re.compile(r"^\s*(\d+)\s+-?\d")
cases = [
    ("one process, 64 envs", ["target/release/keyest", "train", "--variant", "Key2", "--terrain", "flat",
                              "--num-envs", "64", "--iterations", str(iters), "--run", "single", "--runs-dir", runs]),
    ("cluster, 1 worker × 64 envs", ["target/release/keyest", "up", "--workers", "1", "--envs-per-worker", "64",
                                     "--iterations", str(iters), "--run", "one", "--port", "7491", "--runs-dir", runs]),
    ("cluster, 2 workers × 32 envs", ["target/release/keyest", "up", "--workers", "2", "--envs-per-worker", "32",
                                      "--iterations", str(iters), "--run", "two", "--port", "7492", "--runs-dir", runs]),
]
results = []
for name, cmd in cases:
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stamps = {}
    for line in p.stdout:
        m = row.match(line)
        if m:
            stamps[int(m.group(1))] = time.monotonic()
    err = p.stderr.read()
    p.wait()
    first, last = min(stamps), max(stamps)
    rate = (last - first) * 3072 / (stamps[last] - stamps[first])
    bps = re.search(r"\((\d+) bytes per sample\)", err)
    results.append((name, rate, bps.group(1) if bps else "–"))
    print(f"{name}: {rate:.0f} samples/s over iterations {first}..{last}", file=sys.stderr)
base = results[0][1]
print("\n| setting | samples/s | ratio to one process | chunk bytes per sample |")
print("|---|---|---|---|")
for name, rate, bps in results:
    print(f"| {name} | {rate:,.0f} | {rate / base:.2f}× | {bps} |")
