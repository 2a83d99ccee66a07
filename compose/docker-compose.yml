# CausalNav in containers: one Zenoh router and one container per service.
#
#   docker compose -f compose/docker-compose.yml up --build                  # no simulator
#   CAUSALNAV_CLOCK__SOURCE=sim docker compose -f compose/docker-compose.yml --profile sim up --build
#                                                                            # with the simulator
#
# Every service is built from the one image (compose/Dockerfile) and configured only through
# the CAUSALNAV_* environment variables that shared/config.py reads. See compose/README.md.
name: causalnav

# What every service container shares. A service that needs more environment merges
# *causalnav-env into its own `environment` (a `<<` merge is shallow: a service's own
# `environment` would otherwise replace this one whole).
x-causalnav-service: &causalnav-service
  build:
    context: ..
    dockerfile: compose/Dockerfile
  depends_on:
    - router
  restart: unless-stopped
  init: true
  stop_grace_period: 10s
  environment: &causalnav-env
    CAUSALNAV_ROBOT: r1
    # The hub is the router container; the list is JSON.
    CAUSALNAV_ZENOH__CONNECT: '["tcp/router:7447"]'
    # Port 0 on every interface of the container: peers learn each other's endpoints from
    # the router (gossip) and mesh directly inside the compose network.
    CAUSALNAV_ZENOH__LISTEN: '["tcp/0.0.0.0:0"]'
    # The wall clock on a robot; with the simulator, its clock: CAUSALNAV_CLOCK__SOURCE=sim
    # docker compose --profile sim up (stamps and timeouts are then in simulated seconds).
    CAUSALNAV_CLOCK__SOURCE: ${CAUSALNAV_CLOCK__SOURCE:-wall}
    # The one offline map every service loads, as a path inside the containers (mount the file,
    # e.g. a `volumes:` entry in an override file); empty: central Helsinki, inside the image.
    CAUSALNAV_MAP: ${CAUSALNAV_MAP:-}

services:
  router:
    # The official Zenoh router (zenohd), the same release as the eclipse-zenoh Python package.
    image: eclipse/zenoh:1.10.2
    # Inside the compose network only; nothing is published on the host. Multicast scouting
    # is off, as in the Python defaults: services find the router by its name.
    command: ["-l", "tcp/[::]:7447", "--no-multicast-scouting"]
    restart: unless-stopped
    init: true
    environment:
      RUST_LOG: info

  # The simulator is in the "sim" profile, like `causalnav up --sim`: on a robot the sensor
  # driver publishes instead. `--profile sim` (or COMPOSE_PROFILES=sim) starts it.
  sim:
    <<: *causalnav-service
    profiles: ["sim"]
    command: ["python", "-m", "services.sim"]

  perception:
    <<: *causalnav-service
    command: ["python", "-m", "services.perception"]

  graph:
    <<: *causalnav-service
    command: ["python", "-m", "services.graph"]
    environment:
      <<: *causalnav-env
      # The graph is the robot's memory: its SQLite store lives on a named volume, so it
      # survives the container being recreated (and a crash: every delta is committed first).
      CAUSALNAV_GRAPH__STORE: /var/lib/causalnav/graph.sqlite
    volumes:
      - graph-store:/var/lib/causalnav

  retrieval:
    <<: *causalnav-service
    command: ["python", "-m", "services.retrieval"]
    environment:
      <<: *causalnav-env
      # Inside the container the API listens on every interface so the port can be published.
      CAUSALNAV_RETRIEVAL__HTTP_HOST: 0.0.0.0
      CAUSALNAV_RETRIEVAL__HTTP_PORT: "8080"
      # Listening beyond loopback, the API requires a bearer token for goals and the LLM
      # setting; compose refuses to start without one: CAUSALNAV_API_TOKEN=... docker compose up
      CAUSALNAV_RETRIEVAL__API_TOKEN: ${CAUSALNAV_API_TOKEN:?set CAUSALNAV_API_TOKEN, the bearer token goals need}
    ports:
      # Published on the host's loopback only. To serve other machines, publish on every
      # interface ("8080:8080") or on one address ("192.168.1.10:8080:8080").
      - "127.0.0.1:8080:8080"
    healthcheck:
      # python:3.11-slim has no curl; urlopen raises (exit 1) on a refused connection or an error status.
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/healthz', timeout=2)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 15s

  planner:
    <<: *causalnav-service
    command: ["python", "-m", "services.planner"]

  control:
    <<: *causalnav-service
    command: ["python", "-m", "services.control"]
    volumes:
      # the NMPC's compiled functions (about 20 s to build in the background): kept across restarts
      - control-cache:/home/causalnav/.cache/causalnav

volumes:
  graph-store:
  control-cache:
