# Prometheus scrape config: the shore half (deploy/shore/compose.yaml).
# One job per service (job = service name), on the fixed metrics port its TOML sets
# (deploy/vehicle/config, deploy/shore/config). Checked by `promtool check config`.
global:
  scrape_interval: 5s
  evaluation_interval: 5s
  external_labels:
    side: shore

rule_files:
  - alerts.yml  # relative to this file: /etc/prometheus/ in the container

scrape_configs:
  - job_name: prometheus
    static_configs:
      - targets: ["localhost:9090"]
  - job_name: brain_gateway
    static_configs:
      - targets: ["brain_gateway:9106"]
  - job_name: heuristic_vlm
    static_configs:
      - targets: ["heuristic_vlm:9107"]
