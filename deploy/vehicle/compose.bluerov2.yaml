# On a BlueROV2: the vehicle compose file with the MAVLink bridge in the simulator's place and the
# camera on BlueOS's H.264 stream. Use it on top of compose.yaml:
#   docker compose -f deploy/vehicle/compose.yaml -f deploy/vehicle/compose.bluerov2.yaml up --build
# The simulator is left out (profile "sim"); the bridge has its own Zenoh identity
# (vehicle.mavlink_bridge: it may publish nav/state and vehicle/status) and mounts its bundle only.
# The sonar service drives the vehicle's Ping360 (Ethernet, through BlueOS's network) instead of
# the simulated one: deploy/vehicle/config/sonar_ping360.toml.
x-uvla-service: &uvla-service
  image: ${UVLA_IMAGE:-uvla:latest}
  build:
    context: ../..
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  stop_grace_period: 15s
  depends_on:
    - vehicle-router

services:
  sim:
    profiles: ["sim"]

  mavlink_bridge:
    <<: *uvla-service
    command: ["mavlink_bridge", "--config", "/etc/uvla/vehicle/mavlink_bridge.toml"]
    ports:
      - "14550:14550/udp"   # BlueOS's MAVLink endpoint (UDP client) sends here
    volumes:
      - ./config:/etc/uvla/vehicle:ro
      - ${UVLA_SECRETS_DIR:-../secrets/deploy}/vehicle/mavlink_bridge:/etc/uvla/secrets/vehicle/mavlink_bridge:ro
    environment:
      UVLA_MAVLINK_BRIDGE__BUS__ZENOH_CONFIG_FILE: /etc/uvla/secrets/vehicle/mavlink_bridge/zenoh.json5
    healthcheck:
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 30s
      test: ["CMD", "uvla-healthcheck", "mavlink_bridge", "9110"]

  camera:
    command: ["camera", "--config", "/etc/uvla/vehicle/camera_bluerov2.toml"]
    ports:
      - "5600:5600/udp"     # BlueOS's default video stream

  sonar:
    command: ["sonar", "--config", "/etc/uvla/vehicle/sonar_ping360.toml"]

  cerebellum:
    environment:
      # No step before the bridge reports the mission's preflight passed (mode set, armed).
      UVLA_CEREBELLUM__WAIT_FOR_VEHICLE: "true"
