# Alert rules for the vehicle team (loaded by every prometheus config of deploy/prometheus).
# Metric names are those of docs/metrics.md; `promtool check rules` validates the file.
groups:
  - name: uvla
    rules:
      - alert: ServiceDown
        expr: up{job!="prometheus"} == 0
        for: 30s
        labels: { severity: critical }
        annotations:
          summary: "{{ $labels.job }} does not answer on its metrics endpoint"
      - alert: MpcSolveSlow
        # The control period is 20 ms: a p95 solve above 15 ms leaves no margin.
        expr: histogram_quantile(0.95, sum by (le) (rate(uvla_mpc_solve_seconds_bucket[1m]))) > 0.015
        for: 1m
        labels: { severity: warning }
        annotations:
          summary: "MPC p95 solve time {{ $value | humanizeDuration }} (period 20 ms)"
      - alert: MpcSolverFailing
        expr: rate(uvla_mpc_solver_failures_total[1m]) > 0
        for: 30s
        labels: { severity: warning }
        annotations:
          summary: "MPC solves fail; the fallback controller is in use"
      - alert: ModelFallbacks
        expr: sum(rate(uvla_cerebellum_fallbacks_total[5m])) > 0.05
        for: 2m
        labels: { severity: warning }
        annotations:
          summary: "The cerebellum keeps replacing model decisions with safe holds"
      - alert: BadModelReplies
        expr: sum by (role) (rate(uvla_vlm_bad_replies_total[5m])) > 0.05
        for: 2m
        labels: { severity: warning }
        annotations:
          summary: "{{ $labels.role }} model replies fail to parse or validate"
      - alert: LinkDropping
        expr: sum by (direction) (rate(uvla_link_dropped_total[5m])) > 0
        for: 5m
        labels: { severity: info }
        annotations:
          summary: "The link drops messages ({{ $labels.direction }})"
      - alert: MessagesRejected
        expr: sum by (key) (rate(uvla_messages_rejected_total[5m])) > 0
        for: 1m
        labels: { severity: warning }
        annotations:
          summary: "Undecodable or invalid messages on {{ $labels.key }}"
      - alert: SimStalled
        expr: rate(uvla_sim_stalls_total[1m]) > 0
        for: 30s
        labels: { severity: warning }
        annotations:
          summary: "The simulator waits for a participant (lockstep stall)"
