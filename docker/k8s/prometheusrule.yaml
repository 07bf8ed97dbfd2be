# The rules of docker/prometheus/rules/sncm.yml for the Prometheus Operator (tests/docker checks they
# are the same groups). kube-prometheus-stack picks PrometheusRules by its release label.
apiVersion: monitoring.coreos.com/v1
kind: PrometheusRule
metadata:
  name: sncm
  labels:
    app.kubernetes.io/name: sncm
    release: kube-prometheus-stack
spec:
  groups:
  - name: sncm-drift
    rules:
    - record: sncm:drift_sample_share:by_command
      expr: |
        sum by (command) (sncm_drift * sncm_monitor_passages)
          / clamp_min(sum by (command) (sncm_monitor_passages), 1)
    - alert: SNCMCommandDrift
      expr: sncm:drift_sample_share:by_command >= 0.5
      for: 5m
      labels:
        severity: warning
      annotations:
        summary: Command '{{ $labels.command }}' is not being followed
        description: '{{ $value | humanizePercentage }} of the judged passages held for command ''{{ $labels.command
          }}'' are in windows whose verdict is "not followed" (passages that steer unlike every demonstration of the
          command, or frozen or stalled input), for 5 minutes. Look at /dashboard or GET /monitor on a replica: its
          steering and input blocks say which.'
    - alert: SNCMReplicaDrift
      expr: sncm_drift == 1 and on (command) (sncm:drift_sample_share:by_command < 0.5)
      for: 15m
      labels:
        severity: info
      annotations:
        summary: Replica {{ $labels.instance }} alone flags '{{ $labels.command }}' as not followed
        description: Only this replica's verdict for '{{ $labels.command }}' is "not followed". Check that the
          load balancer spreads agents evenly and that every replica serves the same model (sncm_model_info).
  - name: sncm-serving
    rules:
    - alert: SNCMNotReady
      expr: sncm_ready == 0
      for: 5m
      labels:
        severity: warning
      annotations:
        summary: Replica {{ $labels.instance }} has no bundle loaded
        description: '/v2/health/ready answers 400: the bundle failed to load or verify. See the replica''s log
          and sncm_reloads_total{outcome="failed"}.'
    - alert: SNCMRequestsRejected
      expr: |
        sum(rate(sncm_requests_total{outcome="rejected"}[5m]))
          / sum(rate(sncm_requests_total[5m])) > 0.01
      for: 5m
      labels:
        severity: warning
      annotations:
        summary: '{{ $value | humanizePercentage }} of frames rejected with 503 (queue full)'
        description: Add replicas (raise the HPA's maxReplicas) or CPUs per replica.
