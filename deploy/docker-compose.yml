# The cluster as containers, secure by default: every link is mutual TLS with certificates
# from one CA, access control by certificate name at the router and at the learner, and
# workers and the robot agent run only weights signed by the learner's key. Every service
# connects to the router (multicast scouting does not cross Docker bridges), which is the one
# port published on the host; the roles join it as Zenoh clients (`--mode client`). First: deploy/build-image.sh and deploy/make-secrets.sh. Then:
#   docker-compose -f deploy/docker-compose.yml up -d --scale worker=2   (or `docker compose ...`)
# Live metrics from the host:
#   curl http://127.0.0.1:8000/keyest/cluster/metrics/latest
#   target/release/keyest metrics --run cluster --connect tls/127.0.0.1:7447 \
#     --zenoh-config deploy/secrets/operator-host.json5
# Every service gives up on a TCP connection after 5 unanswered retransmissions (about 13 s)
# instead of Linux's 15 (about 15 min): Zenoh closes a link it can no longer write to by
# flushing it first, a flush to a peer that vanished with data in flight waits for TCP to give
# up, and the reconnection starts only when that close returns (docs/deploy.md, "Restarts").
services:
  router:
    image: keyest:local
    command: ["keyest", "router", "--listen", "tls/0.0.0.0:7447",
              "--zenoh-config", "/zenoh/router.json5", "--http", "0.0.0.0:8000"]
    ports: ["127.0.0.1:7447:7447", "127.0.0.1:8000:8000"]
    volumes: ["./secrets:/secrets:ro", "./zenoh:/zenoh:ro"]
    restart: on-failure
    sysctls: [net.ipv4.tcp_retries2=5]
    healthcheck:
      test: ["CMD", "keyest", "status", "--role", "router", "--connect", "tls/127.0.0.1:7447",
             "--zenoh-config", "/zenoh/operator.json5"]
      interval: 15s
      timeout: 10s
      retries: 3
  learner:
    image: keyest:local
    command: ["keyest", "learner", "--run", "cluster", "--connect", "tls/router:7447", "--mode", "client",
              "--runs-dir", "/data/runs", "--iterations", "${ITERATIONS:-200}", "--num-envs", "32",
              "--resume", "auto", "--checkpoint-every", "10",
              "--zenoh-config", "/zenoh/learner.json5",
              "--signing-key", "/secrets/learner.key"]
    volumes: ["./runs:/data/runs", "./secrets:/secrets:ro", "./zenoh:/zenoh:ro"]
    depends_on: [router]
    restart: on-failure
    sysctls: [net.ipv4.tcp_retries2=5]
    healthcheck:
      test: ["CMD", "keyest", "status", "--run", "cluster", "--role", "learner",
             "--connect", "tls/router:7447", "--zenoh-config", "/zenoh/learner.json5"]
      interval: 30s
      timeout: 15s
      retries: 3
  worker:
    # Scalable: each replica takes its id (and seed) from its container's host name.
    image: keyest:local
    command: ["keyest", "worker", "--run", "cluster", "--id-from-hostname", "--num-envs", "16",
              "--terrain", "flat", "--connect", "tls/router:7447", "--mode", "client",
              "--zenoh-config", "/zenoh/worker.json5",
              "--trusted-key", "/secrets/learner.pub"]
    volumes: ["./secrets:/secrets:ro", "./zenoh:/zenoh:ro"]
    depends_on: [router]
    restart: on-failure
    sysctls: [net.ipv4.tcp_retries2=5]
    healthcheck:
      # Healthy while the learner counts this worker alive.
      test: ["CMD", "keyest", "status", "--run", "cluster", "--role", "worker",
             "--id-from-hostname", "--connect", "tls/router:7447",
             "--zenoh-config", "/zenoh/worker.json5"]
      interval: 30s
      timeout: 15s
      retries: 3
  robot:
    image: keyest:local
    command: ["keyest", "agent", "--run", "cluster", "--id", "sim0", "--connect", "tls/router:7447",
              "--mode", "client",
              "--zenoh-config", "/zenoh/agent.json5",
              "--trusted-key", "/secrets/learner.pub"]
    volumes: ["./secrets:/secrets:ro", "./zenoh:/zenoh:ro"]
    # SCHED_FIFO for the 100 Hz loop (granted only where the host lets containers use
    # real-time scheduling; otherwise the agent says so and runs at normal priority).
    cap_add: [SYS_NICE]
    depends_on: [router]
    restart: on-failure
    sysctls: [net.ipv4.tcp_retries2=5]
    healthcheck:
      test: ["CMD", "keyest", "status", "--role", "robot", "--id", "sim0",
             "--connect", "tls/router:7447", "--zenoh-config", "/zenoh/agent.json5"]
      interval: 30s
      timeout: 15s
      retries: 3
