# Dashboards provisioned from files: deploy/grafana/dashboards is mounted at /var/lib/grafana/dashboards.
apiVersion: 1
providers:
  - name: uvla
    folder: UnderwaterVLA
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
