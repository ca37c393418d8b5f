"""Cluster samples/s with 1, 2 and 3 worker containers (deploy/docker-compose.yml) against the
same roles as local processes on this machine, in one run.

Both sides run the same thing: `keyest router`, a learner and N workers (16 envs each; the
learner's iterations are 32 envs × 48 steps = 1,536 samples), mutual TLS with `keyest certs`,
signed weights, every role a client of the router, RAYON_NUM_THREADS=2 per process as in the
image. The compose side leaves out the robot agent (`--scale robot=0`) so that both sides run
the same processes. Throughput is timed from the learner's iteration 2 to its last (start-up
excluded), by the timestamps of its log lines. Needs the image (deploy/build-image.sh) and
the secrets (deploy/make-secrets.sh).
Usage: python3 bench/compose_bench.py [--iterations N]
"""
import argparse, datetime, os, re, shutil, subprocess, tempfile, time

ap = argparse.ArgumentParser()
ap.add_argument("--iterations", type=int, default=16)
a = ap.parse_args()
root = os.path.abspath(os.path.dirname(__file__) + "/..")
keyest = os.path.join(root, "target/release/keyest")
secrets = os.path.join(root, "deploy/secrets")
SAMPLES = 32 * 48
compose_cmd = (["docker", "compose"] if subprocess.run(
    ["docker", "compose", "version"], capture_output=True).returncode == 0 else ["docker-compose"])
compose = compose_cmd + ["-p", "keyest-compose-bench", "-f", os.path.join(root, "deploy/docker-compose.yml")]


def rate(stamps):
    its = sorted(i for i in stamps if i >= 2)
    first, last = its[0], its[-1]
    return (last - first) * SAMPLES / (stamps[last] - stamps[first])


def containers(n):
    subprocess.run(compose + ["down", "-t", "5"], capture_output=True)
    shutil.rmtree(os.path.join(root, "deploy/runs"), ignore_errors=True)
    env = dict(os.environ, ITERATIONS=str(a.iterations))
    subprocess.run(compose + ["up", "-d", "--scale", f"worker={n}", "--scale", "robot=0"],
                   env=env, check=True, capture_output=True)
    learner = subprocess.run(compose + ["ps", "-q", "learner"], capture_output=True,
                             text=True).stdout.strip()
    subprocess.run(["docker", "wait", learner], capture_output=True)
    logs = subprocess.run(["docker", "logs", "-t", learner], capture_output=True, text=True)
    subprocess.run(compose + ["down", "-t", "5"], capture_output=True)
    stamps = {}
    for line in (logs.stdout + logs.stderr).splitlines():
        m = re.match(r"^(\S+)\s+\s*(\d+)\s+-?\d", line)
        if m:
            t = datetime.datetime.fromisoformat(m.group(1)[:26].rstrip("Z"))
            stamps[int(m.group(2))] = t.timestamp()
    return rate(stamps)


def processes(n, port):
    work = tempfile.mkdtemp(prefix="keyest-compose-bench-")
    env = dict(os.environ, RAYON_NUM_THREADS="2")
    z = lambda role: ["--zenoh-config", f"{secrets}/local/{role}.json5"]
    ep = f"tls/127.0.0.1:{port}"
    router = subprocess.Popen([keyest, "router", "--listen", ep] + z("router"), cwd=work, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    learner = subprocess.Popen(
        [keyest, "learner", "--run", "bench", "--connect", ep, "--mode", "client",
         "--runs-dir", "runs", "--iterations", str(a.iterations), "--num-envs", "32",
         "--signing-key", f"{secrets}/learner.key"] + z("learner"),
        cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    workers = [subprocess.Popen(
        [keyest, "worker", "--run", "bench", "--id", f"w{i}", "--num-envs", "16", "--terrain",
         "flat", "--connect", ep, "--mode", "client", "--trusted-key",
         f"{secrets}/learner.pub"] + z("worker"),
        cwd=work, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for i in range(n)]
    stamps = {}
    for line in learner.stdout:
        m = re.match(r"^\s*(\d+)\s+-?\d", line)
        if m:
            stamps[int(m.group(1))] = time.time()
    learner.wait()
    for p in workers + [router]:
        p.terminate()
        p.wait()
    return rate(stamps)


# The secrets' Zenoh configs name /secrets/certs; the local processes need host paths.
local = os.path.join(secrets, "local")
os.makedirs(local, exist_ok=True)
for role in ("router", "learner", "worker"):
    text = open(os.path.join(secrets, "certs", f"{role}.json5")).read()
    open(os.path.join(local, f"{role}.json5"), "w").write(
        text.replace("/secrets/certs", os.path.join(secrets, "certs")))
rows = []
for n in (1, 2, 3):
    c = containers(n)
    p = processes(n, 7580 + n)
    rows.append((n, c, p))
    print(f"{n} worker(s): containers {c:,.0f} samples/s, processes {p:,.0f}", flush=True)
print(f"\nCPU: {os.cpu_count()} cores; {a.iterations} iterations of {SAMPLES} samples each")
print("| workers | containers samples/s | local processes samples/s | containers / processes |")
print("|---|---|---|---|")
for n, c, p in rows:
    print(f"| {n} | {c:,.0f} | {p:,.0f} | {c / p:.2f}× |")
