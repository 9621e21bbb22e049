# The vehicle's half of the split deployment: its own Zenoh router and the vehicle's services.
# The only way to shore is the link emulator, which also holds a session on the shore's router.
#   deploy/make_certs.sh                              # once: CA, certificates, passwords (deploy/secrets/)
#   docker compose -f deploy/vehicle/compose.yaml up --build
# Every Zenoh link is TLS with mutual authentication + user/password + access control
# (deploy/zenoh/vehicle.json5); each service logs in with its own client file from make_certs.sh.
# Generate the secrets with SHORE_ROUTER_ENDPOINT=tls/<shore host>:7447 (and SHORE_ROUTER_SAN on
# shore) so that the link emulator finds the shore router.

x-uvla-service: &uvla-service
  image: ${UVLA_IMAGE:-uvla:latest}
  build:
    context: ../..
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  stop_grace_period: 15s
  depends_on:
    - vehicle-router
  volumes:
    - ./config:/etc/uvla/vehicle:ro
    - ${UVLA_SECRETS_DIR:-../secrets}:/etc/uvla/secrets:ro

x-health: &health
  interval: 10s
  timeout: 5s
  retries: 3
  start_period: 30s

services:
  vehicle-router:
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    command: ["-c", "/etc/zenoh/router.json5", "--rest-http-port", "8000"]
    volumes:
      - ../zenoh/vehicle.json5:/etc/zenoh/router.json5:ro
      - ${UVLA_SECRETS_DIR:-../secrets}:/etc/uvla/secrets:ro
    healthcheck:
      <<: *health
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/local/router"]

  sim:
    <<: *uvla-service
    command: ["sim", "--config", "/etc/uvla/vehicle/sim.toml"]
    environment:
      UVLA_SIM__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/sim.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "sim", "9101"]

  camera:
    <<: *uvla-service
    command: ["camera", "--config", "/etc/uvla/vehicle/camera.toml"]
    environment:
      UVLA_CAMERA__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/camera.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "camera", "9102"]

  enhance:
    <<: *uvla-service
    command: ["enhance", "--config", "/etc/uvla/vehicle/enhance.toml"]
    environment:
      UVLA_ENHANCE__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/enhance.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "enhance", "9103"]

  mpc:
    <<: *uvla-service
    command: ["mpc", "--config", "/etc/uvla/vehicle/mpc.toml"]
    environment:
      UVLA_MPC__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/mpc.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "mpc", "9104"]

  cerebellum:
    <<: *uvla-service
    command: ["cerebellum", "--config", "/etc/uvla/vehicle/cerebellum.toml"]
    environment:
      UVLA_CEREBELLUM__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/cerebellum.json5
      UVLA_CEREBELLUM__VLM__BASE_URL: ${UVLA_CEREBELLUM_VLM_URL:-http://heuristic_vlm:8100/v1}
      UVLA_CEREBELLUM__VLM__MODEL: ${UVLA_CEREBELLUM_VLM_MODEL:-uvla-heuristic}
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "cerebellum", "9105"]

  heuristic_vlm:
    <<: *uvla-service
    command: ["heuristic_vlm", "--config", "/etc/uvla/vehicle/heuristic_vlm.toml"]
    environment:
      UVLA_HEURISTIC_VLM__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/heuristic_vlm.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "heuristic_vlm", "9107"]

  link_emu:
    <<: *uvla-service
    command: ["link_emu", "--config", "/etc/uvla/vehicle/link_emu.toml"]
    environment:
      # Vehicle side through the vehicle router, shore side through the shore router (TLS, user link_emu).
      UVLA_LINK_EMU__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/link_emu.json5
      UVLA_LINK_EMU__SHORE_BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/shore/link_emu.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "link_emu", "9108"]

  recorder:
    <<: *uvla-service
    command: ["recorder", "--config", "/etc/uvla/vehicle/recorder.toml"]
    environment:
      UVLA_RECORDER__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/recorder.json5
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets}:/etc/uvla/secrets:ro
      - recordings:/var/lib/uvla/recordings
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "recorder", "9109"]

  diag:
    <<: *uvla-service
    command: ["diag", "--config", "/etc/uvla/vehicle/diag.toml"]
    environment:
      UVLA_DIAG__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/diag.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "diag", "9110"]

  vllm:
    image: vllm/vllm-openai:v0.8.5
    profiles: ["gpu"]
    restart: unless-stopped
    ipc: host
    command: ["--model", "Qwen/Qwen2.5-VL-7B-Instruct", "--max-model-len", "16384", "--port", "8000"]
    environment:
      HF_TOKEN: ${HF_TOKEN:-}
    volumes:
      - hf-cache:/root/.cache/huggingface
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    healthcheck:
      <<: *health
      start_period: 600s
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=5)"]

  prometheus:
    image: prom/prometheus:v2.53.0
    restart: unless-stopped
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.retention.time=15d"]
    volumes:
      - ../prometheus/vehicle.yml:/etc/prometheus/prometheus.yml:ro
      - ../prometheus/alerts.yml:/etc/prometheus/alerts.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    healthcheck:
      <<: *health
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:9090/-/ready"]

  grafana:
    image: grafana/grafana:11.1.0
    restart: unless-stopped
    depends_on:
      - prometheus
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-admin}
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/uvla.json
    volumes:
      - ../grafana/provisioning:/etc/grafana/provisioning:ro
      - ../grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "127.0.0.1:3000:3000"
    healthcheck:
      <<: *health
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:3000/api/health"]

volumes:
  recordings:
  prometheus-data:
  grafana-data:
  hf-cache:
