# A gather3d run as a docker-compose deployment: a router, the world, robots (identical replicas
# that claim their ids from the world), the observer and the driver. Made for and tested with
# deploy/compose-test.sh (docker-compose 1.29 and compose v2 both read it). By hand:
#
#   .venv/bin/gather3d credentials --config my.json --out run     # config.json + secrets/ (RUN_ID inside)
#   sudo chown -R 10001:10001 run results                          # the image's user reads and writes them
#   RUN_DIR=$PWD/run RESULTS_DIR=$PWD/results RUN_ID=... \
#     docker compose -f deploy/compose.yaml up --scale robot=10 --exit-code-from driver
#
# The driver exits 0 when the swarm gathered; the results (config.json, events.msgpack,
# summary.json) land in RESULTS_DIR/run and the recording in RESULTS_DIR/recording. While the
# run records, a browser on the host watches it at http://127.0.0.1:9090/ (the observer's
# web viewer; WEB_VIEWER_PORT and WEB_VIEWER_GRPC_PORT move it); afterwards
# `gather3d view RESULTS_DIR/recording/recording.rrd --web` serves the finished recording.
# The router and the world are the run's authority: they get the run directory (the user
# dictionary, the router ids, every password: the world hands each claimed robot its own).
# Every other service gets one credentials file, as a compose secret. (No top-level `name`:
# docker-compose 1.29 refuses it; give the project with -p.)

x-gather3d: &gather3d
  image: ${GATHER3D_IMAGE:-gather3d:latest}
  restart: "no"

services:
  router:
    <<: *gather3d
    command: ["router", "--listen", "tcp/0.0.0.0:7447", "--run-dir", "/srv/run", "--no-shm"]
    volumes: ["${RUN_DIR:?set RUN_DIR to the run directory}:/srv/run:ro"]
    healthcheck:
      test: ["CMD", "python3", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 1)"]
      interval: 1s
      timeout: 2s
      retries: 60

  world:
    <<: *gather3d
    command: ["world", "--config", "/srv/run/config.json", "--out", "/srv/run", "--connect", "tcp/router:7447",
              "--linger", "120", "--quiet"]
    volumes: ["${RUN_DIR}:/srv/run"]
    depends_on:
      router: {condition: service_healthy}
    healthcheck:
      # The world opens its event log once its session is up, just before it declares itself.
      # (events.msgpack, the binary event log; gather3d events prints it.)
      test: ["CMD-SHELL", "ls /srv/run/events.* >/dev/null 2>&1"]
      interval: 1s
      timeout: 2s
      retries: 60

  robot:
    <<: *gather3d
    # Identical replicas (docker compose up --scale robot=N): each asks the world for a free id.
    command: ["robots", "--claim", "1", "--run-id", "${RUN_ID:?set RUN_ID}", "--connect", "tcp/router:7447",
              "--credentials", "/run/secrets/claimant"]
    secrets: [claimant]
    depends_on:
      world: {condition: service_healthy}

  observer:
    <<: *gather3d
    # It also serves the Rerun web viewer while it records: the page on WEB_VIEWER_PORT and its data on
    # WEB_VIEWER_GRPC_PORT, published on the host's loopback under the same numbers (the page names the
    # data's port, so the two must match): open the address in logs (`docker compose logs observer`).
    command: ["observer", "--run-id", "${RUN_ID}", "--out", "/srv/recording", "--connect", "tcp/router:7447",
              "--credentials", "/run/secrets/observer",
              "--web-viewer", "${WEB_VIEWER_PORT:-9090}", "--web-grpc-port", "${WEB_VIEWER_GRPC_PORT:-9091}",
              "--web-bind", "0.0.0.0"]
    ports:
      - "127.0.0.1:${WEB_VIEWER_PORT:-9090}:${WEB_VIEWER_PORT:-9090}"
      - "127.0.0.1:${WEB_VIEWER_GRPC_PORT:-9091}:${WEB_VIEWER_GRPC_PORT:-9091}"
    secrets: [observer]
    volumes: ["${RESULTS_DIR:?set RESULTS_DIR}/recording:/srv/recording"]
    depends_on:
      world: {condition: service_healthy}

  driver:
    <<: *gather3d
    command: ["drive", "--run-id", "${RUN_ID}", "--out", "/srv/results/run", "--wait-observer", "--quiet",
              "--ready-timeout", "${READY_TIMEOUT_S:-180}", "--connect", "tcp/router:7447",
              "--credentials", "/run/secrets/orchestrator"]
    secrets: [orchestrator]
    volumes: ["${RESULTS_DIR}:/srv/results"]
    depends_on:
      world: {condition: service_healthy}

secrets:
  claimant: {file: "${RUN_DIR}/secrets/claimant.json"}
  observer: {file: "${RUN_DIR}/secrets/observer.json"}
  orchestrator: {file: "${RUN_DIR}/secrets/orchestrator.json"}
