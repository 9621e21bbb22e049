# Prometheus scrape config: the full-stack compose (deploy/compose.yaml).
# One job per service (job = service name), on the fixed metrics port its TOML sets
# (deploy/vehicle/config, deploy/shore/config). Checked by `promtool check config`.
# The vehicle's targets carry `vehicle` (its bus.vehicle_id): the dashboard's vehicle selector and
# fleet overview filter on it (`uvla fleet --prometheus-targets` labels each vehicle's the same way).
global:
  scrape_interval: 5s
  evaluation_interval: 5s
  external_labels:
    side: sim

rule_files:
  - alerts.yml  # relative to this file: /etc/prometheus/ in the container

scrape_configs:
  - job_name: prometheus
    static_configs:
      - targets: ["localhost:9090"]
  - job_name: sim
    static_configs:
      - targets: ["sim:9101"]
        labels: { vehicle: auv0 }
  - job_name: camera
    static_configs:
      - targets: ["camera:9102"]
        labels: { vehicle: auv0 }
  - job_name: enhance
    static_configs:
      - targets: ["enhance:9103"]
        labels: { vehicle: auv0 }
  - job_name: mpc
    static_configs:
      - targets: ["mpc:9104"]
        labels: { vehicle: auv0 }
  - job_name: cerebellum
    static_configs:
      - targets: ["cerebellum:9105"]
        labels: { vehicle: auv0 }
  - job_name: heuristic_vlm
    static_configs:
      - targets: ["heuristic_vlm:9107"]
        labels: { vehicle: auv0 }
  - job_name: link_emu
    static_configs:
      - targets: ["link_emu:9108"]
        labels: { vehicle: auv0 }
  - job_name: recorder
    static_configs:
      - targets: ["recorder:9109"]
        labels: { vehicle: auv0 }
  - job_name: sonar
    static_configs:
      - targets: ["sonar:9111"]
        labels: { vehicle: auv0 }
  - job_name: diag
    static_configs:
      - targets: ["diag:9110"]
        labels: { vehicle: auv0 }
  - job_name: brain_gateway
    static_configs:
      - targets: ["brain_gateway:9106"]
