# The cluster as containers, secure by default: every link is mutual TLS with certificates
# from one CA, and workers and the robot agent run only weights signed by the learner's key.
# Multicast scouting does not cross Docker bridges, so every service connects to the learner
# by name. First: deploy/build-image.sh and deploy/make-secrets.sh. Then:
#   docker-compose -f deploy/docker-compose.yml up --scale worker=2   (or `docker compose ...`)
# Live metrics from the host:
#   target/release/keyest metrics --run cluster --connect tls/127.0.0.1:7447 \
#     --zenoh-config deploy/secrets/operator-host.json5
services:
  learner:
    image: keyest:local
    command: ["keyest", "learner", "--run", "cluster", "--listen", "tls/0.0.0.0:7447",
              "--runs-dir", "/data/runs", "--iterations", "${ITERATIONS:-200}", "--num-envs", "32",
              "--resume", "auto", "--checkpoint-every", "10",
              "--zenoh-config", "/secrets/certs/learner.json5",
              "--signing-key", "/secrets/learner.key"]
    ports: ["127.0.0.1:7447:7447"]
    volumes: ["./runs:/data/runs", "./secrets:/secrets:ro"]
    restart: on-failure
  worker:
    # Scalable: each replica takes its id (and seed) from its container's host name.
    image: keyest:local
    command: ["keyest", "worker", "--run", "cluster", "--id-from-hostname", "--num-envs", "16",
              "--terrain", "flat", "--connect", "tls/learner:7447",
              "--zenoh-config", "/secrets/certs/worker.json5",
              "--trusted-key", "/secrets/learner.pub"]
    volumes: ["./secrets:/secrets:ro"]
    depends_on: [learner]
    restart: on-failure
  robot:
    image: keyest:local
    command: ["keyest", "agent", "--run", "cluster", "--id", "sim0", "--connect", "tls/learner:7447",
              "--zenoh-config", "/secrets/certs/agent.json5",
              "--trusted-key", "/secrets/learner.pub"]
    volumes: ["./secrets:/secrets:ro"]
    # SCHED_FIFO for the 100 Hz loop (granted only where the host lets containers use
    # real-time scheduling; otherwise the agent says so and runs at normal priority).
    cap_add: [SYS_NICE]
    depends_on: [learner]
    restart: on-failure
