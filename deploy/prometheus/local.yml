# Prometheus for the embedded local stack (`uvla up`, services on free loopback ports):
#   uvla up --prometheus-targets out/prometheus/targets.json
#   prometheus --config.file=deploy/prometheus/local.yml --storage.tsdb.path=out/prometheus/data
# The launcher writes one file_sd target per service (label `service`); the job is named after it,
# as in the compose deployments. Relative paths are relative to this file.
global:
  scrape_interval: 5s
  evaluation_interval: 5s
  external_labels:
    side: local

rule_files:
  - alerts.yml

scrape_configs:
  - job_name: uvla
    file_sd_configs:
      - files: ["../../out/prometheus/targets.json"]
        refresh_interval: 5s
    relabel_configs:
      - source_labels: [service]
        target_label: job
