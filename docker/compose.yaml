# fleetsafe deployment: the REST service, a zenohd router for live telemetry, a Dask scheduler
# and two Dask workers (scale with `docker compose up --scale worker=N`). See docker/README.md.
#
# Every variable below is a setting the processes read (service/settings.py, the telemetry
# settings of service/telemetry.py, the FLEETSAFE_ASSIST_* settings of service/assist_config.py);
# tests/integration/test_deployment.py checks them against those settings models, and
# `python -m service.topology` starts this same topology as local processes.

name: fleetsafe

x-fleetsafe-image: &fleetsafe-image
  image: fleetsafe:0.1.0
  build:
    context: ..
    dockerfile: docker/Dockerfile

services:
  zenohd:
    # Keep the tag in step with the eclipse-zenoh Python package (pip show eclipse-zenoh).
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"  # `fleetsafe watch --connect tcp/HOST:7447` and other subscribers
    restart: unless-stopped

  scheduler:
    <<: *fleetsafe-image
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    expose:
      - "8786"
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8786), 3)"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 10s
    restart: unless-stopped

  worker:
    <<: *fleetsafe-image
    # One thread per worker: each run is one SUMO process (libsumo holds one simulation).
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--no-dashboard",
              "--preload", "service.dask_preload"]
    environment:
      # The runs' worker processes publish telemetry through the router.
      FLEETSAFE_TELEMETRY: "on"
      FLEETSAFE_ZENOH_MODE: client
      FLEETSAFE_ZENOH_CONNECT: tcp/zenohd:7447
    healthcheck:
      disable: true
    deploy:
      replicas: 2
    depends_on:
      scheduler:
        condition: service_healthy
      zenohd:
        condition: service_started
    restart: unless-stopped

  service:
    <<: *fleetsafe-image
    command: ["fleetsafe", "serve", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      FLEETSAFE_DATA_DIR: /data
      # Comma-separated keys for writes; empty: the service creates one at first start and
      # prints it once (docker compose logs service).
      FLEETSAFE_API_KEYS: ${FLEETSAFE_API_KEYS:-}
      FLEETSAFE_READS_NEED_KEY: ${FLEETSAFE_READS_NEED_KEY:-false}
      FLEETSAFE_DASK_ADDRESS: tcp://scheduler:8786
      FLEETSAFE_MAX_RUNS: "10000"
      FLEETSAFE_MAX_BODY_BYTES: "1000000"
      FLEETSAFE_MAX_ATTEMPTS: "3"
      FLEETSAFE_CORS_ORIGINS: ${FLEETSAFE_CORS_ORIGINS:-}
      # On SIGTERM (docker compose stop) running runs get this long, then go back in the
      # queue; kept below stop_grace_period, after which Docker kills the container.
      FLEETSAFE_SHUTDOWN_GRACE_S: "20"
      FLEETSAFE_LOG_FORMAT: json
      FLEETSAFE_LOG_LEVEL: INFO
      # Campaign progress goes through the router (the service joins it as a client).
      FLEETSAFE_TELEMETRY: "on"
      FLEETSAFE_ZENOH_ROUTER: external
      FLEETSAFE_ZENOH_MODE: client
      FLEETSAFE_ZENOH_CONNECT: tcp/zenohd:7447
      # What the assist does in the campaigns the service creates: each run's spec records
      # these values and the worker it lands on uses them (its own FLEETSAFE_ASSIST_* do not
      # count).
      FLEETSAFE_ASSIST_AUTO_AVOIDANCE: "true"
      FLEETSAFE_ASSIST_ACTIVATION_FACTOR: "0.95"
      FLEETSAFE_ASSIST_LATERAL_MARGIN_M: "0.3"
    ports:
      - "8000:8000"
    stop_grace_period: 30s
    volumes:
      - fleetsafe-data:/data
    depends_on:
      scheduler:
        condition: service_healthy
      zenohd:
        condition: service_started
    restart: unless-stopped

volumes:
  fleetsafe-data:
