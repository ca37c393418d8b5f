# The keyest image: the release `keyest` binary, the shared libraries they link, and the robot model.
# `deploy/build-image.sh` assembles `rootfs/` from a host build (no registry is needed, so the
# image builds offline); with registry access, a multi-stage build on rust:bookworm and
# debian:bookworm-slim would do the same.
FROM scratch
COPY rootfs/ /
ENV KEYEST_MODEL=/opt/keyest/wukong4.urdf \
    RAYON_NUM_THREADS=2
WORKDIR /data
