#!/usr/bin/env bash
# The compose cluster end to end on this machine's Docker engine, with whichever Compose tool
# it has (`docker compose` or Debian's `docker-compose`): images built offline, secure by
# default (mutual TLS, access control, signed weights), everything through `keyest router`.
# Checks, in order: training progresses and its metrics answer over HTTP (curl); a worker
# killed by the kernel (SIGKILL of its process, as the OOM killer does) is restarted by the
# policy while training goes on; `docker restart learner` resumes from the volume's checkpoint
# and the workers carry on unrestarted; `--scale worker=3` mid-run adds a worker that
# contributes chunks; a worker cut off the network for 30 s rejoins; the robot agent keeps its
# loop through all of it. Prints what it measured; exits non-zero at the first check that
# fails, with the services' logs.
# Usage: deploy/test-compose.sh   (about 5 minutes after the image is built)
set -Eeuo pipefail
cd "$(dirname "$0")/.."
project=keyest-compose-test
compose() {
  if docker compose version >/dev/null 2>&1; then
    docker compose -p "$project" -f deploy/docker-compose.yml "$@"
  else
    docker-compose -p "$project" -f deploy/docker-compose.yml "$@"
  fi
}
http=http://127.0.0.1:8000/keyest
say() { printf '%s  %s\n' "$(date +%T)" "$*"; }
fail() {
  say "FAILED: $*"
  compose ps || true
  compose logs --tail 40 || true
  exit 1
}
# `wait_for SECONDS WHAT CMD...`: runs CMD every 2 s until it succeeds (CMD's arguments are
# expanded once, so what must be read again each time belongs in a function).
wait_for() {
  local limit=$1 what=$2
  shift 2
  local end=$((SECONDS + limit))
  until "$@" >/dev/null 2>&1; do
    [ "$SECONDS" -lt "$end" ] || fail "$what (after ${limit} s)"
    sleep 2
  done
}
json() { python3 -c "import json,sys; v=json.load(sys.stdin); print($1)"; }
version() { curl -sf "$http/cluster/metrics/latest" | json 'v["policy_version"]'; }
version_above() { [ "$(version)" -gt "$1" ]; }
worker_ids() { compose ps -q worker | while read -r c; do docker inspect -f '{{.Config.Hostname}}' "$c"; done; }
accepted() { curl -sf "$http/cluster/metrics/workers" | json "v['$1']['chunks_accepted']"; }
accepted_above() { [ "$(accepted "$1")" -gt "$2" ]; }
alive() { [ "$(curl -sf "$http/cluster/metrics/workers" | json "v['$1']['alive']")" = True ]; }
restarts() { docker inspect -f '{{.RestartCount}}' "$1"; }
running() { [ "$(docker inspect -f '{{.State.Running}}' "$1")" = true ]; }
restarted_since() { [ "$(restarts "$1")" -gt "$2" ]; }
workers_are() { [ "$(compose ps -q worker | wc -l)" -eq "$1" ]; }

deploy/build-image.sh
deploy/make-secrets.sh
compose down -t 5 >/dev/null 2>&1 || true
rm -rf deploy/runs
trap 'compose down -t 5 >/dev/null 2>&1 || true' EXIT
trap 'fail "line $LINENO: $BASH_COMMAND"' ERR
ITERATIONS=100000 compose up -d --scale worker=2

say "training, metrics over HTTP"
wait_for 240 "a weights version above 3 over curl" version_above 3
v0=$(version)
say "policy version $v0; workers: $(worker_ids | tr '\n' ' ')"
curl -sf "$http/cluster/metrics/latest" >/dev/null || fail "metrics over curl"

say "a worker killed by the kernel comes back"
victim=$(compose ps -q worker | sed -n 1p)
before=$(restarts "$victim")
kill -9 "$(docker inspect -f '{{.State.Pid}}' "$victim")"
wait_for 60 "the killed worker restarted" restarted_since "$victim" "$before"
wait_for 60 "the restarted worker running" running "$victim"
v1=$(version)
wait_for 120 "training goes on after the kill" version_above "$v1"
say "worker restarted ($(restarts "$victim") restarts), policy version $(version)"

say "the learner restarted resumes from its checkpoint"
learner=$(compose ps -q learner)
declare -A worker_restarts
for c in $(compose ps -q worker); do worker_restarts[$c]=$(restarts "$c"); done
wait_for 120 "a checkpoint on the volume" test -e deploy/runs/cluster/checkpoints/latest
v_before=$(version)
docker restart -t 10 "$learner" >/dev/null
wait_for 120 "the learner answers again" version_above 0
v_after=$(version)
resumed_at=$(compose logs learner 2>&1 | grep -o "resumed .* at iteration [0-9]*" | tail -1 | grep -o "[0-9]*$") \
  || fail "the learner's log says it resumed"
[ "$resumed_at" -ge 10 ] || fail "resumed at iteration $resumed_at (checkpoints come every 10)"
w=$(worker_ids | sed -n 1p)
a=$(accepted "$w")
wait_for 120 "worker $w's chunks accepted after the learner's restart" accepted_above "$w" "$a"
for c in $(compose ps -q worker); do
  [ "$(restarts "$c")" = "${worker_restarts[$c]}" ] || fail "worker $c restarted with the learner"
done
say "resumed at iteration $resumed_at (version $v_before before the restart, $v_after after); workers unrestarted"

say "scaled to three workers mid-run"
compose up -d --no-recreate --scale worker=3 >/dev/null 2>&1
wait_for 60 "three worker containers" workers_are 3
for w in $(worker_ids); do
  wait_for 180 "worker $w contributes chunks" accepted_above "$w" 0
done
say "three workers contribute: $(worker_ids | while read -r w; do printf '%s=%s ' "$w" "$(accepted "$w")"; done)"

say "a worker cut off the network for 30 s rejoins"
cut=$(compose ps -q worker | tail -1)
cut_id=$(docker inspect -f '{{.Config.Hostname}}' "$cut")
net=$(docker inspect -f '{{range $k, $v := .NetworkSettings.Networks}}{{$k}}{{end}}' "$cut")
docker network disconnect "$net" "$cut"
sleep 30
a=$(accepted "$cut_id")
docker network connect "$net" "$cut"
back=$SECONDS
# Its TCP gives up on the dead connection in about 13 s (the services' tcp_retries2), Zenoh
# then tries every 1-4 s (10 s per try while the network is away), and the next chunk takes a
# few seconds: 4-27 s measured, so 90 s is a failure and not a slow machine.
wait_for 90 "worker $cut_id alive again" alive "$cut_id"
wait_for 90 "worker $cut_id's chunks accepted again" accepted_above "$cut_id" "$a"
dropped=$(curl -sf "$http/cluster/metrics/dropped" | json "v['by_worker'].get('$cut_id', {})")
say "worker $cut_id rejoined $((SECONDS - back)) s after the network came back ($(accepted "$cut_id") chunks accepted; dropped by reason: $dropped)"

say "the robot agent kept its loop"
status=$(curl -sf "$http/robot/sim0/status") || fail "robot status over curl"
echo "$status" | json '"ticks %s, deadline misses %s, policy version %s, mode %s" % (v["ticks"], v["deadline_misses"], v["policy_version"], v["mode"])'
ticks=$(echo "$status" | json 'v["ticks"]')
[ "$ticks" -gt 1000 ] || fail "the robot agent ticked only $ticks times"
compose ps
say "all compose checks passed"
