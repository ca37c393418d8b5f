"""The robot agent's loop with and without Foxglove clients on the live view.

Runs `keyest up` (2 workers × 32 envs, the CPU preset's 3,072-sample iterations, flat ground,
the simulated robot agent at 100 Hz: both cores loaded) in four cases, alternating, for each
repeat: no live view; `--foxglove` with no client; one client subscribed to every channel and
reading all of it; one client that subscribes to every channel and never reads (a stalled
viewer). The agent's report (ticks, deadline misses, jitter, tick time, telemetry dropped) is
read from the run's `robot-sim0.json`; the reading client counts what it received.

Needs `pip install websockets`. Usage: python3 bench/live_bench.py [--iterations N] [--repeats R]
"""
import argparse, json, os, subprocess, sys, tempfile, threading, time

from websockets.sync.client import connect

ap = argparse.ArgumentParser()
ap.add_argument("--iterations", type=int, default=12)
ap.add_argument("--repeats", type=int, default=2)
ap.add_argument("--no-build", action="store_true")
a = ap.parse_args()
if not a.no_build:
    subprocess.run(["cargo", "build", "--release", "-q", "-p", "keyest"], check=True)
runs = tempfile.mkdtemp(prefix="keyest-live-bench-")


def client(port, read, stop, counts):
    """A Foxglove client: subscribe to every advertised channel; read all of it, or nothing."""
    deadline = time.monotonic() + 60
    while True:
        try:
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                return
            time.sleep(0.2)
    subscribed = set()
    with ws:
        while not stop.is_set():
            try:
                m = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:
                return
            if isinstance(m, str):
                v = json.loads(m)
                if v.get("op") == "advertise":
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in v["channels"] if c["id"] not in subscribed]
                    subscribed.update(c["id"] for c in v["channels"])
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    if not read:
                        stop.wait()  # a stalled viewer: subscribed, reads nothing more
                        return
            else:
                counts["messages"] = counts.get("messages", 0) + 1


def run_case(case, tag, port, live_port):
    cmd = ["target/release/keyest", "up", "--iterations", str(a.iterations), "--run", tag,
           "--port", str(port), "--runs-dir", runs]
    if case != "no live view":
        cmd += ["--foxglove", f"127.0.0.1:{live_port}"]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stop, counts, t = threading.Event(), {}, None
    if case in ("one reading client", "one stalled client"):
        t = threading.Thread(target=client, args=(live_port, case == "one reading client", stop, counts))
        t.start()
    p.wait()
    stop.set()
    if t:
        t.join()
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed (exit {p.returncode})")
    with open(os.path.join(runs, tag, "robot-sim0.json")) as f:
        return json.load(f), counts.get("messages")


cases = ["no live view", "live view, no client", "one reading client", "one stalled client"]
results = []
port = 7700
for r in range(a.repeats):
    for case in cases:
        port += 2
        rep, received = run_case(case, f"{case.replace(' ', '-').replace(',', '')}-{r}", port, port + 1)
        print(f"{case}, repeat {r}: {rep['ticks']} ticks, {rep['deadline_misses']} misses", file=sys.stderr)
        results.append((case, r, rep, received))

with open("/proc/cpuinfo") as f:
    model = next((l.split(":", 1)[1].strip() for l in f if l.startswith("model name")), "?")
print(f"\nMachine: {model}, {os.cpu_count()} cores; `keyest up`, {a.iterations} iterations a case.\n")
print("| case | repeat | ticks | deadline misses | jitter p99 µs | tick p99 µs | telemetry dropped | messages the client read |")
print("|---|---|---|---|---|---|---|---|")
for case, r, rp, received in results:
    print(f"| {case} | {r} | {rp['ticks']:,} | {rp['deadline_misses']} "
          f"({100.0 * rp['deadline_misses'] / max(1, rp['ticks']):.2f} %) | {rp['loop_jitter']['p99_us']:.0f} | "
          f"{rp['tick']['p99_us']:.0f} | {rp.get('telemetry_dropped', '–')} | "
          f"{received if received is not None else '–'} |")
for case in cases:
    rows = [x[2] for x in results if x[0] == case]
    ticks = sum(x["ticks"] for x in rows)
    misses = sum(x["deadline_misses"] for x in rows)
    print(f"\n{case}: {misses} misses in {ticks:,} ticks ({100.0 * misses / max(1, ticks):.3f} %)", end="")
print()
