"""Cluster throughput and the robot agent's weight swap latency over mutual TLS against plain
TCP, and with signed weights against unsigned, on this machine, in one run.

Each setting runs `keyest learner`, two `keyest worker` processes (32 envs each: the CPU
preset's 3,072-sample iterations, flat ground) and one simulated `keyest agent`:
  - plain TCP, unsigned weights;
  - plain TCP, signed weights (`keyest keygen`; workers and agent trust the key);
  - mutual TLS (`keyest certs`), signed weights: the secure deployment.
Settings alternate `--repeats` times. Throughput is timed from the first iteration row to the
last (start-up excluded); swap latency is the agent's own (learner's publication to swapped
in at a tick), from the report it prints when stopped. Prints a Markdown table with ratios to
the first setting.
Usage: python3 bench/tls_bench.py [--iterations N] [--repeats R]
"""
import argparse, json, os, re, signal, subprocess, tempfile, time

ap = argparse.ArgumentParser()
ap.add_argument("--iterations", type=int, default=10)
ap.add_argument("--repeats", type=int, default=2)
a = ap.parse_args()
subprocess.run(["cargo", "build", "--release", "-q", "-p", "keyest"], check=True)
keyest = os.path.abspath("target/release/keyest")
work = tempfile.mkdtemp(prefix="keyest-tls-bench-")
subprocess.run([keyest, "certs", "--out", "certs", "--roles", "learner,worker,agent"], cwd=work,
               check=True, stdout=subprocess.DEVNULL)
subprocess.run([keyest, "keygen", "--out", "keys/learner"], cwd=work, check=True,
               stdout=subprocess.DEVNULL)
row = re.compile(r"^\s*(\d+)\s+-?\d")
SETTINGS = [("tcp", False), ("tcp", True), ("tls", True)]
NAMES = {("tcp", False): "plain TCP, unsigned", ("tcp", True): "plain TCP, signed",
         ("tls", True): "mutual TLS, signed"}


def once(proto, signed, port, tag):
    run = f"{proto}{'s' if signed else 'u'}{tag}"
    zc = lambda role: ["--zenoh-config", f"certs/{role}.json5"] if proto == "tls" else []
    sign = ["--signing-key", "keys/learner.key"] if signed else []
    trust = ["--trusted-key", "keys/learner.pub"] if signed else ["--allow-unsigned-weights"]
    ep = f"{proto}/127.0.0.1:{port}"
    learner = subprocess.Popen(
        [keyest, "learner", "--run", run, "--listen", ep, "--iterations", str(a.iterations),
         "--num-envs", "64", "--runs-dir", "runs"] + zc("learner") + sign,
        cwd=work, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    workers = [subprocess.Popen(
        [keyest, "worker", "--run", run, "--id", f"w{i}", "--connect", ep, "--num-envs", "32",
         "--terrain", "flat", "--threads", "1", "--seed", str(i + 1)] + zc("worker") + trust,
        cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(2)]
    agent = subprocess.Popen(
        [keyest, "agent", "--run", run, "--id", f"b{tag}", "--connect", ep] + zc("agent") + trust,
        cwd=work, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    stamps = {}
    for line in learner.stdout:
        m = row.match(line)
        if m:
            stamps[int(m.group(1))] = time.monotonic()
    learner.wait()
    agent.send_signal(signal.SIGTERM)
    report = json.loads(agent.communicate(timeout=30)[0])
    for w in workers:
        w.terminate()
        w.wait()
    first, last = min(stamps), max(stamps)
    rate = (last - first) * 3072 / (stamps[last] - stamps[first])
    swap = report["weight_swap_latency"]
    return rate, swap["p50_us"] / 1e3, swap["p99_us"] / 1e3, report["weights_swapped"]


results = {s: [] for s in SETTINGS}
for r in range(a.repeats):
    for k, s in enumerate(SETTINGS):
        results[s].append(once(*s, 7520 + 3 * r + k, r))
        rate, p50, p99, n = results[s][-1]
        print(f"{NAMES[s]} #{r}: {rate:.0f} samples/s, swap p50 {p50:.0f} ms p99 {p99:.0f} ms "
              f"({n} swaps)", flush=True)
base = max(x[0] for x in results[SETTINGS[0]])
print(f"\nCPU: {os.cpu_count()} cores; {a.repeats} runs of {a.iterations} iterations each")
print("| link, weights | samples/s (runs) | best, ratio | swap p50 ms (runs) | swap p99 ms (runs) |")
print("|---|---|---|---|---|")
for s in SETTINGS:
    xs = results[s]
    best = max(x[0] for x in xs)
    print(f"| {NAMES[s]} | {' / '.join(f'{x[0]:,.0f}' for x in xs)} | {best:,.0f}, "
          f"{best / base:.2f}× | {' / '.join(f'{x[1]:.0f}' for x in xs)} | "
          f"{' / '.join(f'{x[2]:.0f}' for x in xs)} |")
