# Full-stack simulation: `docker compose -f deploy/compose.yaml up --build`
#   - the Zenoh router (official eclipse/zenoh image, deploy/zenoh/local.json5),
#   - every service of the stack from one image (docker/Dockerfile; the command picks the service),
#   - the embedded model server (heuristic_vlm) for both the cerebellum and the cloud-brain gateway,
#   - Prometheus (deploy/prometheus/prometheus.yml) and Grafana (provisioned data source + dashboard).
# Options:
#   GPU:   `docker compose -f deploy/compose.yaml --env-file deploy/gpu.env up` adds vLLM serving
#          Qwen2.5-VL-7B-Instruct (profile `gpu`) and points the cerebellum at it.
#   Cloud: `--env-file deploy/cloud.env` points the gateway at DashScope QVQ-Max; the key is read
#          from deploy/dashscope.env (DASHSCOPE_API_KEY=...), which is git-ignored.
# Every service reads its TOML from deploy/{vehicle,shore}/config and takes the deployment's
# endpoints from UVLA_<SERVICE>__... variables; health checks read its metrics endpoint.

x-uvla-service: &uvla-service
  image: ${UVLA_IMAGE:-uvla:latest}
  build:
    context: ..
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  stop_grace_period: 15s
  depends_on:
    - zenoh-router
  volumes:
    - ./vehicle/config:/etc/uvla/vehicle:ro
    - ./shore/config:/etc/uvla/shore:ro

x-health: &health
  interval: 10s
  timeout: 5s
  retries: 3
  start_period: 30s

services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    # The image's entrypoint is zenohd: the command holds zenohd's arguments only.
    command: ["-c", "/etc/zenoh/router.json5", "--rest-http-port", "8000"]
    volumes:
      - ./zenoh/local.json5:/etc/zenoh/router.json5:ro
    healthcheck:
      <<: *health
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/local/router"]

  sim:
    <<: *uvla-service
    command: ["sim", "--config", "/etc/uvla/vehicle/sim.toml"]
    environment:
      UVLA_SIM__BUS__CONNECT: '["tcp/zenoh-router:7447"]'
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "sim", "9101"]

  camera:
    <<: *uvla-service
    command: ["camera", "--config", "/etc/uvla/vehicle/camera.toml"]
    environment:
      UVLA_CAMERA__BUS__CONNECT: '["tcp/zenoh-router:7447"]'
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "camera", "9102"]

  sonar:
    <<: *uvla-service
    command: ["sonar", "--config", "/etc/uvla/vehicle/sonar.toml"]
    environment:
      UVLA_SONAR__BUS__CONNECT: '["tcp/zenoh-router:7447"]'
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "sonar", "9111"]

  enhance:
    <<: *uvla-service
    command: ["enhance", "--config", "/etc/uvla/vehicle/enhance.toml"]
    environment:
      UVLA_ENHANCE__BUS__CONNECT: '["tcp/zenoh-router:7447"]'
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "enhance", "9103"]

  mpc:
    <<: *uvla-service
    command: ["mpc", "--config", "/etc/uvla/vehicle/mpc.toml"]
    environment:
      UVLA_MPC__BUS__CONNECT: '["tcp/zenoh-router:7447"]'
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "mpc", "9104"]

  cerebellum:
    <<: *uvla-service
    command: ["cerebellum", "--config", "/etc/uvla/vehicle/cerebellum.toml"]
    environment:
      UVLA_CEREBELLUM__BUS__CONNECT: '["tcp/zenoh-router:7447"]'
      # The `gpu` setting (deploy/gpu.env) points these at vLLM.
      UVLA_CEREBELLUM__VLM__BASE_URL: ${UVLA_CEREBELLUM_VLM_URL:-http://heuristic_vlm:8100/v1}
      UVLA_CEREBELLUM__VLM__MODEL: ${UVLA_CEREBELLUM_VLM_MODEL:-uvla-heuristic}
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "cerebellum", "9105"]

  heuristic_vlm:
    <<: *uvla-service
    command: ["heuristic_vlm", "--config", "/etc/uvla/vehicle/heuristic_vlm.toml"]
    environment:
      UVLA_HEURISTIC_VLM__BUS__CONNECT: '["tcp/zenoh-router:7447"]'
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "heuristic_vlm", "9107"]

  link_emu:
    <<: *uvla-service
    command: ["link_emu", "--config", "/etc/uvla/vehicle/link_emu.toml"]
    environment:
      # One router here: the shore side (shore_bus unset) uses the same endpoint.
      UVLA_LINK_EMU__BUS__CONNECT: '["tcp/zenoh-router:7447"]'
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "link_emu", "9108"]

  recorder:
    <<: *uvla-service
    command: ["recorder", "--config", "/etc/uvla/vehicle/recorder.toml"]
    environment:
      UVLA_RECORDER__BUS__CONNECT: '["tcp/zenoh-router:7447"]'
    volumes:
      - ./vehicle/config:/etc/uvla/vehicle:ro
      - recordings:/var/lib/uvla/recordings
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "recorder", "9109"]

  diag:
    <<: *uvla-service
    command: ["diag", "--config", "/etc/uvla/vehicle/diag.toml"]
    environment:
      UVLA_DIAG__BUS__CONNECT: '["tcp/zenoh-router:7447"]'
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "diag", "9110"]

  brain_gateway:
    <<: *uvla-service
    command: ["brain_gateway", "--config", "/etc/uvla/shore/brain_gateway.toml"]
    # No secret in the repo: the `cloud` setting names an env file outside git (DASHSCOPE_API_KEY=...).
    env_file:
      - ${UVLA_BRAIN_SECRETS_ENV:-./shore/gateway.env}
    environment:
      UVLA_BRAIN_GATEWAY__BUS__CONNECT: '["tcp/zenoh-router:7447"]'
      UVLA_BRAIN_GATEWAY__VLM__BASE_URL: ${UVLA_BRAIN_VLM_URL:-http://heuristic_vlm:8100/v1}
      UVLA_BRAIN_GATEWAY__VLM__MODEL: ${UVLA_BRAIN_VLM_MODEL:-uvla-heuristic}
      UVLA_BRAIN_GATEWAY__VLM__API_KEY_ENV: DASHSCOPE_API_KEY
      UVLA_BRAIN_GATEWAY__VLM__STREAM: ${UVLA_BRAIN_VLM_STREAM:-auto}
      UVLA_BRAIN_GATEWAY__VLM__STRUCTURED_OUTPUT: ${UVLA_BRAIN_VLM_STRUCTURED_OUTPUT:-auto}
      UVLA_BRAIN_GATEWAY__VLM__TIMEOUT_S: ${UVLA_BRAIN_VLM_TIMEOUT_S:-60}
    healthcheck:
      <<: *health
      test: ["CMD", "uvla-healthcheck", "brain_gateway", "9106"]

  vllm:
    # GPU profile: Qwen2.5-VL-7B-Instruct behind vLLM's OpenAI-compatible API (about 17 GB of
    # weights in bf16; needs one GPU with >= 24 GB and the NVIDIA container toolkit).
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
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./prometheus/alerts.yml:/etc/prometheus/alerts.yml:ro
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
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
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
