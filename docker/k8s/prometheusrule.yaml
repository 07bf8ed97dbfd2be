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
        sum by (command) (sncm_drift * sncm_monitor_samples)
          / sum by (command) (sncm_monitor_samples)
    - alert: SNCMCommandDrift
      expr: sncm:drift_sample_share:by_command >= 0.5
      for: 5m
      labels:
        severity: warning
      annotations:
        summary: Served steering for '{{ $labels.command }}' no longer matches its prior
        description: '{{ $value | humanizePercentage }} of the steering samples held for command ''{{ $labels.command
          }}'' are in windows whose Bhattacharyya distance to the prior is above the bundle''s calibrated threshold,
          for 5 minutes. The policy is likely doing something other than the command (command mismatch) or the input
          traffic has shifted. Look at /dashboard or GET /monitor on a replica.'
    - alert: SNCMReplicaDrift
      expr: sncm_drift == 1 and on (command) (sncm:drift_sample_share:by_command < 0.5)
      for: 15m
      labels:
        severity: info
      annotations:
        summary: Replica {{ $labels.instance }} alone flags drift on '{{ $labels.command }}'
        description: Only this replica's window for '{{ $labels.command }}' is over its threshold. Check that the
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
