# The vehicle's half of the split deployment: its own Zenoh router and the vehicle's services.
# The only way to shore is the link emulator, which also holds a session on the shore's router.
#   deploy/make_certs.sh             # once, on the machine that keeps the CA (deploy/secrets/ca/)
#   copy deploy/secrets/deploy/vehicle and deploy/secrets/deploy/shore/link_emu to the vehicle host
#   docker compose -f deploy/vehicle/compose.yaml up --build
# Every Zenoh link is TLS with mutual authentication + access control (deploy/zenoh/vehicle.json5).
# Each container mounts its own bundle only (UVLA_SECRETS_DIR/<side>/<identity>: its certificate,
# key and Zenoh client file); the CA's key never leaves the certificate machine.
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
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/router:/etc/uvla/secrets/vehicle/router:ro
    healthcheck:
      <<: *health
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/local/router"]

  sim:
    <<: *uvla-service
    command: ["sim", "--config", "/etc/uvla/vehicle/sim.toml"]
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/sim:/etc/uvla/secrets/vehicle/sim:ro
    environment:
      UVLA_SIM__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/sim/zenoh.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "sim", "9101"]

  camera:
    <<: *uvla-service
    command: ["camera", "--config", "/etc/uvla/vehicle/camera.toml"]
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/camera:/etc/uvla/secrets/vehicle/camera:ro
    environment:
      UVLA_CAMERA__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/camera/zenoh.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "camera", "9102"]

  sonar:
    <<: *uvla-service
    command: ["sonar", "--config", "/etc/uvla/vehicle/sonar.toml"]
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/sonar:/etc/uvla/secrets/vehicle/sonar:ro
    environment:
      UVLA_SONAR__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/sonar/zenoh.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "sonar", "9111"]

  enhance:
    <<: *uvla-service
    command: ["enhance", "--config", "/etc/uvla/vehicle/enhance.toml"]
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/enhance:/etc/uvla/secrets/vehicle/enhance:ro
    environment:
      UVLA_ENHANCE__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/enhance/zenoh.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "enhance", "9103"]

  mpc:
    <<: *uvla-service
    command: ["mpc", "--config", "/etc/uvla/vehicle/mpc.toml"]
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/mpc:/etc/uvla/secrets/vehicle/mpc:ro
    environment:
      UVLA_MPC__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/mpc/zenoh.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "mpc", "9104"]

  cerebellum:
    <<: *uvla-service
    command: ["cerebellum", "--config", "/etc/uvla/vehicle/cerebellum.toml"]
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/cerebellum:/etc/uvla/secrets/vehicle/cerebellum:ro
    environment:
      UVLA_CEREBELLUM__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/cerebellum/zenoh.json5
      UVLA_CEREBELLUM__VLM__BASE_URL: ${UVLA_CEREBELLUM_VLM_URL:-http://heuristic_vlm:8100/v1}
      UVLA_CEREBELLUM__VLM__MODEL: ${UVLA_CEREBELLUM_VLM_MODEL:-uvla-heuristic}
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "cerebellum", "9105"]

  heuristic_vlm:
    <<: *uvla-service
    command: ["heuristic_vlm", "--config", "/etc/uvla/vehicle/heuristic_vlm.toml"]
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/heuristic_vlm:/etc/uvla/secrets/vehicle/heuristic_vlm:ro
    environment:
      UVLA_HEURISTIC_VLM__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/heuristic_vlm/zenoh.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "heuristic_vlm", "9107"]

  link_emu:
    <<: *uvla-service
    command: ["link_emu", "--config", "/etc/uvla/vehicle/link_emu.toml"]
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/link_emu:/etc/uvla/secrets/vehicle/link_emu:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/shore/link_emu:/etc/uvla/secrets/shore/link_emu:ro
    environment:
      # Vehicle side through the vehicle router, shore side through the shore router: two identities.
      UVLA_LINK_EMU__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/link_emu/zenoh.json5
      UVLA_LINK_EMU__SHORE_BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/shore/link_emu/zenoh.json5
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "link_emu", "9108"]

  recorder:
    <<: *uvla-service
    command: ["recorder", "--config", "/etc/uvla/vehicle/recorder.toml"]
    environment:
      UVLA_RECORDER__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/recorder/zenoh.json5
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/recorder:/etc/uvla/secrets/vehicle/recorder:ro
      - recordings:/var/lib/uvla/recordings
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "recorder", "9109"]

  diag:
    <<: *uvla-service
    command: ["diag", "--config", "/etc/uvla/vehicle/diag.toml"]
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/diag:/etc/uvla/secrets/vehicle/diag:ro
    environment:
      UVLA_DIAG__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/diag/zenoh.json5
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
