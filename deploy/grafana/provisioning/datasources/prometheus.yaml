# Grafana data source, provisioned at start-up: the Prometheus of the same compose project.
apiVersion: 1
datasources:
  - name: Prometheus
    uid: uvla-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
    jsonData:
      timeInterval: 5s
