# The learner on the host's first NVIDIA GPU: an override of docker-compose.yml for an image
# built with KEYEST_FEATURES=cuda deploy/build-image.sh, on a host with the NVIDIA container
# toolkit. Not exercised on this project's machines (none has a GPU):
#   docker-compose -f deploy/docker-compose.yml -f deploy/docker-compose.gpu.yml up -d
services:
  learner:
    command: ["keyest", "learner", "--run", "cluster", "--connect", "tls/router:7447", "--mode", "client",
              "--runs-dir", "/data/runs", "--iterations", "${ITERATIONS:-200}", "--num-envs", "32",
              "--resume", "auto", "--checkpoint-every", "10", "--device", "cuda",
              "--zenoh-config", "/zenoh/learner.json5",
              "--signing-key", "/secrets/learner.key"]
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
