#!/usr/bin/env bash
# Builds the `keyest:local` image offline: the release `keyest` binary from this machine's
# cargo, the shared libraries `ldd` lists for it, and the robot model, in a FROM-scratch image.
# KEYEST_FEATURES=cuda builds the GPU learner's variant (on a host with the CUDA toolkit; the
# driver's libraries come from the host at run time, docker-compose.gpu.yml).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p keyest ${KEYEST_FEATURES:+--features "$KEYEST_FEATURES"}
root=deploy/rootfs
rm -rf "$root"
mkdir -p "$root/usr/local/bin" "$root/opt/keyest" "$root/data" "$root/tmp"
for b in keyest; do
  cp "target/release/$b" "$root/usr/local/bin/"
  # Every absolute path ldd names: the libraries and the dynamic loader itself.
  ldd "target/release/$b" | grep -o '/[^ ]*' | while read -r lib; do
    mkdir -p "$root$(dirname "$lib")"
    cp -L "$lib" "$root$lib"
  done
done
cp sim/assets/wukong4.urdf "$root/opt/keyest/"
docker build -q -t keyest:local -f deploy/Dockerfile deploy
echo "built keyest:local ($(du -sh "$root" | cut -f1) of files)"
