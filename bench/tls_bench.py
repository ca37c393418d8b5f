"""Cluster throughput over mutual TLS against plain TCP, on this machine, in one run.

Runs `keyest learner` and two `keyest worker` processes (32 envs each: the CPU preset's
3,072-sample iterations, flat ground) over `tcp/127.0.0.1`, then over `tls/127.0.0.1` with
certificates from `keyest certs`, alternating `--repeats` times. Throughput is timed from the
first iteration row to the last (start-up excluded). Prints a Markdown table with the ratio.
Usage: python3 bench/tls_bench.py [--iterations N] [--repeats R]
"""
import argparse, os, re, subprocess, tempfile, time

ap = argparse.ArgumentParser()
ap.add_argument("--iterations", type=int, default=10)
ap.add_argument("--repeats", type=int, default=2)
a = ap.parse_args()
subprocess.run(["cargo", "build", "--release", "-q", "-p", "keyest"], check=True)
keyest = os.path.abspath("target/release/keyest")
work = tempfile.mkdtemp(prefix="keyest-tls-bench-")
subprocess.run([keyest, "certs", "--out", "certs", "--roles", "learner,worker"], cwd=work,
               check=True, stdout=subprocess.DEVNULL)
row = re.compile(r"^\s*(\d+)\s+-?\d")


def once(proto, port, tag):
    run = f"{proto}{tag}"
    tls = proto == "tls"
    zc = lambda role: ["--zenoh-config", f"certs/{role}.json5"] if tls else []
    ep = f"{proto}/127.0.0.1:{port}"
    learner = subprocess.Popen(
        [keyest, "learner", "--run", run, "--listen", ep, "--iterations", str(a.iterations),
         "--num-envs", "64", "--runs-dir", "runs"] + zc("learner"),
        cwd=work, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    workers = [subprocess.Popen(
        [keyest, "worker", "--run", run, "--id", f"w{i}", "--connect", ep, "--num-envs", "32",
         "--terrain", "flat", "--threads", "1", "--seed", str(i + 1)] + zc("worker"),
        cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(2)]
    stamps = {}
    for line in learner.stdout:
        m = row.match(line)
        if m:
            stamps[int(m.group(1))] = time.monotonic()
    learner.wait()
    for w in workers:
        w.terminate()
        w.wait()
    first, last = min(stamps), max(stamps)
    return (last - first) * 3072 / (stamps[last] - stamps[first])


rates = {"tcp": [], "tls": []}
for r in range(a.repeats):
    for proto in ("tcp", "tls"):
        rates[proto].append(once(proto, 7520 + 2 * r + (proto == "tls"), r))
        print(f"{proto} #{r}: {rates[proto][-1]:.0f} samples/s", flush=True)
tcp, tls = max(rates["tcp"]), max(rates["tls"])
print(f"\nCPU: {os.cpu_count()} cores; best of {a.repeats}, {a.iterations} iterations each")
print("| link | samples/s | ratio to TCP |\n|---|---|---|")
print(f"| plain TCP | {tcp:,.0f} | 1.00× |")
print(f"| mutual TLS | {tls:,.0f} | {tls / tcp:.2f}× |")
