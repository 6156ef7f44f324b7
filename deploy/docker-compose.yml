# PaPRL's demo as containers: one registry, one environment running a world continuously, and
# one container per active object (agents per class, scaled like any compose service).
#
#   deploy/build-images.sh                                   # the image, from this checkout
#   docker-compose -f deploy/docker-compose.yml up -d        # or `docker compose …`
#   docker-compose -f deploy/docker-compose.yml logs -f env  # one line per episode
#   open http://127.0.0.1:8080/                              # the live viewer
#   docker-compose -f deploy/docker-compose.yml up -d --scale rotating-wall=3   # plug one in
#   docker-compose -f deploy/docker-compose.yml stop arc-wall                   # unplug
#
# Written for both Debian's docker-compose 1.29 and the Compose v2 plugin: file format 2.4
# (`scale`, `depends_on: condition: service_healthy` and variable defaults work in both), no
# `deploy:` keys (1.29 ignores them without --compatibility), and healthchecks from the image.
version: "2.4"

x-agent: &agent
  image: ${PAPRL_IMAGE:-paprl:local}
  command: ["paprl-agent"]
  restart: "no"
  stop_grace_period: 10s
  depends_on:
    env:
      condition: service_healthy
    registry:
      condition: service_healthy
  environment: &agent-env
    PAPRL_ENV: env:50051
    PAPRL_REGISTRY: registry:50052
    PAPRL_LISTEN: 0.0.0.0:50060
    # Every replica advertises its own container (its host name resolves on this network).
    PAPRL_ADVERTISE: "{hostname}:50060"
    PAPRL_METHOD: pap
    # Publish early and often, so that a container scaled in a minute later inherits something.
    PAPRL_PUBLISH_AFTER: "50"
    PAPRL_PUBLISH_EVERY: "50"
    PAPRL_CANDIDATES: "2000"
    RUST_LOG: info

services:
  registry:
    image: ${PAPRL_IMAGE:-paprl:local}
    command: ["paprl-registry"]
    environment:
      PAPRL_LISTEN: 0.0.0.0:50052
      PAPRL_STORE: /data/registry
      RUST_LOG: info
    volumes:
      - registry-data:/data/registry

  env:
    image: ${PAPRL_IMAGE:-paprl:local}
    command: ["paprl-env"]
    environment:
      PAPRL_LISTEN: 0.0.0.0:50051
      PAPRL_SCENE: /scenes/playground.toml
      PAPRL_AUTORUN: "true"
      # Paced so that a person can follow the log; 0 runs flat out.
      PAPRL_EPISODE_INTERVAL_MS: ${PAPRL_EPISODE_INTERVAL_MS:-300}
      PAPRL_SEED: "0"
      # The live viewer: open http://127.0.0.1:8080/ on the host.
      PAPRL_HTTP: 0.0.0.0:8080
      RUST_LOG: info
    volumes:
      - ./scenes:/scenes:ro
    ports:
      # `paprl watch --env 127.0.0.1:50051` from the host.
      - "127.0.0.1:${PAPRL_ENV_PORT:-50051}:50051"
      - "127.0.0.1:${PAPRL_VIEWER_PORT:-8080}:8080"

  rotating-wall:
    <<: *agent
    scale: 2
    environment:
      <<: *agent-env
      PAPRL_CLASS: rotating-wall

  arc-wall:
    <<: *agent
    scale: 1
    environment:
      <<: *agent-env
      PAPRL_CLASS: arc-wall

volumes:
  registry-data:
