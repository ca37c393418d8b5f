#!/usr/bin/env bash
# The compose cluster's secrets, made once on the host into deploy/secrets/ (ignored by git):
# a CA and mutual-TLS certificates for router, learner, worker, agent and the host's operator
# (the containers' Zenoh configs, which name them where they are mounted, are deploy/zenoh/),
# the operator's config for use on the host, and the learner's weights-signing key pair.
# Existing files are kept.
set -euo pipefail
cd "$(dirname "$0")/.."
keyest=target/release/keyest
[ -x "$keyest" ] || cargo build --release -p keyest
out=deploy/secrets
if [ ! -e "$out/certs/ca.pem" ]; then
  "$keyest" certs --out "$out/certs" --roles router,learner,worker,agent,operator --config-dir /secrets/certs
  # The operator's config for use on the host names the host's paths.
  sed "s|/secrets/certs|$PWD/$out/certs|g" "$out/certs/operator.json5" > "$out/operator-host.json5"
fi
[ -e "$out/learner.key" ] || "$keyest" keygen --out "$out/learner"
# The containers run as root from a FROM-scratch image; the secrets stay readable to the owner.
echo "secrets in $out/ (mounted read-only at /secrets)"
