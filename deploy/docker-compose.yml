# The cluster as containers: one learner, two actor workers, one simulated robot agent, on a
# private network. Multicast scouting does not cross Docker bridges, so every service connects
# to the learner by name. Build the image first: deploy/build-image.sh
# Then: docker-compose -f deploy/docker-compose.yml up (or `docker compose ...`)
# Live metrics from the host: target/release/keyest metrics --run cluster
services:
  learner:
    image: keyest:local
    command: ["keyest", "learner", "--run", "cluster", "--listen", "tcp/0.0.0.0:7447",
              "--runs-dir", "/data/runs", "--iterations", "${ITERATIONS:-200}", "--num-envs", "32"]
    ports: ["127.0.0.1:7447:7447"]
    volumes: ["./runs:/data/runs"]
  worker-0:
    image: keyest:local
    command: ["keyest", "worker", "--run", "cluster", "--id", "worker-0", "--num-envs", "16",
              "--terrain", "flat"]
    environment: {KEYEST_ZENOH_CONNECT: "tcp/learner:7447", KEYEST_SEED: "1"}
    depends_on: [learner]
  worker-1:
    image: keyest:local
    command: ["keyest", "worker", "--run", "cluster", "--id", "worker-1", "--num-envs", "16",
              "--terrain", "flat"]
    environment: {KEYEST_ZENOH_CONNECT: "tcp/learner:7447", KEYEST_SEED: "2"}
    depends_on: [learner]
  robot:
    image: keyest:local
    command: ["keyest", "agent", "--run", "cluster", "--id", "sim0"]
    environment: {KEYEST_ZENOH_CONNECT: "tcp/learner:7447"}
    # SCHED_FIFO for the 100 Hz loop (granted only where the host lets containers use
    # real-time scheduling; otherwise the agent says so and runs at normal priority).
    # (here the engine refuses an rtprio ulimit, so the agent runs at normal priority).
    cap_add: [SYS_NICE]
    depends_on: [learner]
