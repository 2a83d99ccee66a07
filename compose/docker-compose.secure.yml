# The secure mode in containers: mutual TLS on every link and the router's access control by
# certificate (shared/secure.py). Make the certificates first, valid for the router's name:
#
#   causalnav certs compose/certs --host router --host localhost --mount /certs
#   docker compose -f compose/docker-compose.yml -f compose/docker-compose.secure.yml up --build
#
# Every service is a TLS client of the router under its own certificate (no peer-to-peer
# links: they would bypass the router's rules). Generated from shared/secure.py's client_env;
# tests/compose/test_compose.py holds the two to each other.
name: causalnav

x-certs: &certs
  - ${CAUSALNAV_CERTS:-./certs}:/certs:ro

services:
  router:
    # zenohd with the configuration `causalnav certs --mount /certs` wrote: TLS listener, mTLS,
    # access control
    command: ["-c", "/certs/zenohd.json5"]
    volumes: *certs
  sim:
    environment:
      CAUSALNAV_ZENOH__MODE: "client"
      CAUSALNAV_ZENOH__LISTEN: '[]'
      CAUSALNAV_ZENOH__CONNECT: '["tls/router:7447"]'
      CAUSALNAV_ZENOH__GOSSIP: "false"
      CAUSALNAV_ZENOH__EXTRA: '{"transport/link/tls/root_ca_certificate": "/certs/ca.pem", "transport/link/tls/enable_mtls": true, "transport/link/tls/listen_private_key": "/certs/causalnav-sim.key", "transport/link/tls/listen_certificate": "/certs/causalnav-sim.pem", "transport/link/tls/connect_private_key": "/certs/causalnav-sim.key", "transport/link/tls/connect_certificate": "/certs/causalnav-sim.pem"}'
    volumes: *certs
  perception:
    environment:
      CAUSALNAV_ZENOH__MODE: "client"
      CAUSALNAV_ZENOH__LISTEN: '[]'
      CAUSALNAV_ZENOH__CONNECT: '["tls/router:7447"]'
      CAUSALNAV_ZENOH__GOSSIP: "false"
      CAUSALNAV_ZENOH__EXTRA: '{"transport/link/tls/root_ca_certificate": "/certs/ca.pem", "transport/link/tls/enable_mtls": true, "transport/link/tls/listen_private_key": "/certs/causalnav-perception.key", "transport/link/tls/listen_certificate": "/certs/causalnav-perception.pem", "transport/link/tls/connect_private_key": "/certs/causalnav-perception.key", "transport/link/tls/connect_certificate": "/certs/causalnav-perception.pem"}'
    volumes: *certs
  graph:
    environment:
      CAUSALNAV_ZENOH__MODE: "client"
      CAUSALNAV_ZENOH__LISTEN: '[]'
      CAUSALNAV_ZENOH__CONNECT: '["tls/router:7447"]'
      CAUSALNAV_ZENOH__GOSSIP: "false"
      CAUSALNAV_ZENOH__EXTRA: '{"transport/link/tls/root_ca_certificate": "/certs/ca.pem", "transport/link/tls/enable_mtls": true, "transport/link/tls/listen_private_key": "/certs/causalnav-graph.key", "transport/link/tls/listen_certificate": "/certs/causalnav-graph.pem", "transport/link/tls/connect_private_key": "/certs/causalnav-graph.key", "transport/link/tls/connect_certificate": "/certs/causalnav-graph.pem"}'
    volumes: *certs
  retrieval:
    environment:
      CAUSALNAV_ZENOH__MODE: "client"
      CAUSALNAV_ZENOH__LISTEN: '[]'
      CAUSALNAV_ZENOH__CONNECT: '["tls/router:7447"]'
      CAUSALNAV_ZENOH__GOSSIP: "false"
      CAUSALNAV_ZENOH__EXTRA: '{"transport/link/tls/root_ca_certificate": "/certs/ca.pem", "transport/link/tls/enable_mtls": true, "transport/link/tls/listen_private_key": "/certs/causalnav-retrieval.key", "transport/link/tls/listen_certificate": "/certs/causalnav-retrieval.pem", "transport/link/tls/connect_private_key": "/certs/causalnav-retrieval.key", "transport/link/tls/connect_certificate": "/certs/causalnav-retrieval.pem"}'
    volumes: *certs
  planner:
    environment:
      CAUSALNAV_ZENOH__MODE: "client"
      CAUSALNAV_ZENOH__LISTEN: '[]'
      CAUSALNAV_ZENOH__CONNECT: '["tls/router:7447"]'
      CAUSALNAV_ZENOH__GOSSIP: "false"
      CAUSALNAV_ZENOH__EXTRA: '{"transport/link/tls/root_ca_certificate": "/certs/ca.pem", "transport/link/tls/enable_mtls": true, "transport/link/tls/listen_private_key": "/certs/causalnav-planner.key", "transport/link/tls/listen_certificate": "/certs/causalnav-planner.pem", "transport/link/tls/connect_private_key": "/certs/causalnav-planner.key", "transport/link/tls/connect_certificate": "/certs/causalnav-planner.pem"}'
    volumes: *certs
  control:
    environment:
      CAUSALNAV_ZENOH__MODE: "client"
      CAUSALNAV_ZENOH__LISTEN: '[]'
      CAUSALNAV_ZENOH__CONNECT: '["tls/router:7447"]'
      CAUSALNAV_ZENOH__GOSSIP: "false"
      CAUSALNAV_ZENOH__EXTRA: '{"transport/link/tls/root_ca_certificate": "/certs/ca.pem", "transport/link/tls/enable_mtls": true, "transport/link/tls/listen_private_key": "/certs/causalnav-control.key", "transport/link/tls/listen_certificate": "/certs/causalnav-control.pem", "transport/link/tls/connect_private_key": "/certs/causalnav-control.key", "transport/link/tls/connect_certificate": "/certs/causalnav-control.pem"}'
    volumes: *certs
