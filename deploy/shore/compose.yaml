# The shore's half of the split deployment: its own Zenoh router (reachable by the vehicle's link
# emulator on port 7447, TLS + mTLS + access control by identity, deploy/zenoh/shore.json5), the
# cloud-brain gateway and its model.
#   deploy/make_certs.sh        # on the machine that keeps the CA; copy deploy/secrets/deploy/shore
#                               # (all but link_emu/, which goes to the vehicle) to the shore host
# Each container mounts its own bundle only (UVLA_SECRETS_DIR/shore/<identity>); the API key file
# goes to the gateway alone.
#   docker compose -f deploy/shore/compose.yaml up --build
#   cloud brain: docker compose -f deploy/shore/compose.yaml --env-file deploy/cloud.env up
#     (then the key file is deploy/shore/dashscope.env, git-ignored; relative paths in the env
#     file are relative to this folder)

x-uvla-service: &uvla-service
  image: ${UVLA_IMAGE:-uvla:latest}
  build:
    context: ../..
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  stop_grace_period: 15s
  depends_on:
    - shore-router

x-health: &health
  interval: 10s
  timeout: 5s
  retries: 3
  start_period: 30s

services:
  shore-router:
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    command: ["-c", "/etc/zenoh/router.json5", "--rest-http-port", "8000"]
    volumes:
      - ../zenoh/shore.json5:/etc/zenoh/router.json5:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/shore/router:/etc/uvla/secrets/shore/router:ro
    ports:
      - "7447:7447"
    healthcheck:
      <<: *health
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/local/router"]

  brain_gateway:
    <<: *uvla-service
    command: ["brain_gateway", "--config", "/etc/uvla/shore/brain_gateway.toml"]
    volumes:
      - ./config:/etc/uvla/shore:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/shore/brain_gateway:/etc/uvla/secrets/shore/brain_gateway:ro
    env_file:
      - ${UVLA_BRAIN_SECRETS_ENV:-./gateway.env}
    environment:
      UVLA_BRAIN_GATEWAY__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/shore/brain_gateway/zenoh.json5
      UVLA_BRAIN_GATEWAY__VLM__BASE_URL: ${UVLA_BRAIN_VLM_URL:-http://heuristic_vlm:8100/v1}
      UVLA_BRAIN_GATEWAY__VLM__MODEL: ${UVLA_BRAIN_VLM_MODEL:-uvla-heuristic}
      UVLA_BRAIN_GATEWAY__VLM__API_KEY_ENV: DASHSCOPE_API_KEY
      UVLA_BRAIN_GATEWAY__VLM__STREAM: ${UVLA_BRAIN_VLM_STREAM:-auto}
      UVLA_BRAIN_GATEWAY__VLM__STRUCTURED_OUTPUT: ${UVLA_BRAIN_VLM_STRUCTURED_OUTPUT:-auto}
      UVLA_BRAIN_GATEWAY__VLM__TIMEOUT_S: ${UVLA_BRAIN_VLM_TIMEOUT_S:-60}
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "brain_gateway", "9106"]

  heuristic_vlm:
    <<: *uvla-service
    command: ["heuristic_vlm", "--config", "/etc/uvla/shore/heuristic_vlm.toml"]
    volumes:
      - ./config:/etc/uvla/shore:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/shore/heuristic_vlm:/etc/uvla/secrets/shore/heuristic_vlm:ro
    environment:
      UVLA_HEURISTIC_VLM__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/shore/heuristic_vlm/zenoh.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "heuristic_vlm", "9107"]

  prometheus:
    image: prom/prometheus:v2.53.0
    restart: unless-stopped
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.retention.time=15d"]
    volumes:
      - ../prometheus/shore.yml:/etc/prometheus/prometheus.yml:ro
      - ../prometheus/alerts.yml:/etc/prometheus/alerts.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    healthcheck:
      <<: *health
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:9090/-/ready"]

volumes:
  prometheus-data:
