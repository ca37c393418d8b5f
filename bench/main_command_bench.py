"""The main command's throughput with and without its robot agent, and the robot loop under it.

Runs `keyest up` (2 workers × 32 envs, the CPU preset's 3,072-sample iterations, flat ground)
with its simulated robot agent and with `--no-robot`, back to back, for each binary given (the
current build first; `--baseline PATH` adds another build of `keyest`, e.g. an older commit's,
run alternately in the same invocation). Throughput is timed from the first metrics row to the
last (start-up excluded) as samples per second of wall time. The robot agent's report (ticks,
deadline misses, jitter, inference, weight swaps) is read from the run's `robot-sim0.json`.
Steal time is read from /proc/stat over each case. Prints Markdown tables.

--sim-config PATH gives this build's `keyest up` a simulator config (e.g. one holding only
`[physics] backend = "native"`); the baseline runs with its own defaults.

Usage: python3 bench/main_command_bench.py [--iterations N] [--repeats R] [--baseline PATH]
       [--sim-config PATH]
"""
import argparse, json, os, re, subprocess, sys, tempfile, time

ap = argparse.ArgumentParser()
ap.add_argument("--iterations", type=int, default=12)
ap.add_argument("--repeats", type=int, default=1)
ap.add_argument("--baseline", help="another keyest binary to run beside this build")
ap.add_argument("--no-build", action="store_true")
ap.add_argument("--sim-config", help="simulator config for this build's runs (not the baseline's)")
a = ap.parse_args()
if not a.no_build:
    subprocess.run(["cargo", "build", "--release", "-q", "-p", "keyest"], check=True)
binaries = [("this build", "target/release/keyest")]
if a.baseline:
    binaries.append(("baseline", a.baseline))
runs = tempfile.mkdtemp(prefix="keyest-main-bench-")
row = re.compile(r"^\s*(\d+)\s+-?\d")


def cpu_times():
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    return sum(v), v[7]  # total jiffies, steal


def run_case(binary, robot, tag, port):
    cmd = [binary, "up", "--iterations", str(a.iterations), "--run", tag, "--port", str(port),
           "--runs-dir", runs]
    if not robot:
        cmd.append("--no-robot")
    if a.sim_config and binary == binaries[0][1]:
        cmd += ["--sim-config", a.sim_config]
    t0, s0 = cpu_times()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    stamps = {}
    for line in p.stdout:
        m = row.match(line)
        if m:
            stamps[int(m.group(1))] = time.monotonic()
    p.wait()
    t1, s1 = cpu_times()
    if p.returncode != 0 or len(stamps) < 3:
        sys.exit(f"{' '.join(cmd)} failed (exit {p.returncode}, {len(stamps)} rows)")
    first, last = min(stamps), max(stamps)
    rate = (last - first) * 3072 / (stamps[last] - stamps[first])
    report = None
    if robot:
        with open(os.path.join(runs, tag, "robot-sim0.json")) as f:
            report = json.load(f)
    return rate, report, 100.0 * (s1 - s0) / max(1, t1 - t0)


results = []
port = 7600
for r in range(a.repeats):
    for name, binary in binaries:
        for robot in (True, False):
            port += 1
            tag = f"{'robot' if robot else 'norobot'}-{name.replace(' ', '')}-{r}"
            rate, report, steal = run_case(binary, robot, tag, port)
            print(f"{name}, {'with' if robot else 'without'} robot, repeat {r}: {rate:.0f} samples/s, steal {steal:.1f} %",
                  file=sys.stderr)
            results.append(dict(binary=name, robot=robot, repeat=r, rate=rate, report=report, steal=steal))

with open("/proc/cpuinfo") as f:
    model = next((l.split(":", 1)[1].strip() for l in f if l.startswith("model name")), "?")
print(f"\nMachine: {model}, {os.cpu_count()} cores; {a.iterations} iterations a case.\n")
print("| binary | repeat | with robot, samples/s | without, samples/s | with / without | steal % |")
print("|---|---|---|---|---|---|")
for name, _ in binaries:
    for r in range(a.repeats):
        w = next(x for x in results if x["binary"] == name and x["repeat"] == r and x["robot"])
        wo = next(x for x in results if x["binary"] == name and x["repeat"] == r and not x["robot"])
        print(f"| {name} | {r} | {w['rate']:,.0f} | {wo['rate']:,.0f} | {w['rate'] / wo['rate']:.2f}× | "
              f"{(w['steal'] + wo['steal']) / 2:.1f} |")
if a.baseline:
    for robot in (True, False):
        new = [x["rate"] for x in results if x["binary"] == "this build" and x["robot"] == robot]
        old = [x["rate"] for x in results if x["binary"] == "baseline" and x["robot"] == robot]
        print(f"\n{'with' if robot else 'without'} robot: this build / baseline = "
              f"{sum(new) / len(new):,.0f} / {sum(old) / len(old):,.0f} = {sum(new) / sum(old):.2f}×")
print("\n| binary | repeat | ticks | deadline misses | jitter p99 µs | tick p99 µs | inference p50 / p99 µs | swaps | swap p99 ms | simulated robot behind, periods |")
print("|---|---|---|---|---|---|---|---|---|---|")
for x in results:
    if not x["robot"]:
        continue
    rp = x["report"]
    print(f"| {x['binary']} | {x['repeat']} | {rp['ticks']:,} | {rp['deadline_misses']} "
          f"({100.0 * rp['deadline_misses'] / max(1, rp['ticks']):.2f} %) | {rp['loop_jitter']['p99_us']:.0f} | "
          f"{rp['tick']['p99_us']:.0f} | {rp['inference']['p50_us']:.0f} / {rp['inference']['p99_us']:.0f} | "
          f"{rp['weights_swapped']} | {rp['weight_swap_latency']['p99_us'] / 1e3:.1f} | "
          f"{rp.get('robot_late_steps', 'in the tick')} |")
