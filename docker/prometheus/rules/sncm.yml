# Alerts on sncm-serve metrics (service/metrics.py). The same groups are in k8s/prometheusrule.yaml
# (tests/docker checks that the two match). Each replica runs its own drift monitor over the traffic
# it is sent, so drift is judged across replicas, weighted by the samples each holds.
groups:
  - name: sncm-drift
    rules:
      - record: sncm:drift_sample_share:by_command
        # Share of the held steering samples that sit in a window flagged as drifting: a replica that
        # just started (few samples, no verdict yet) barely counts; 1 = every replica drifts.
        expr: |
          sum by (command) (sncm_drift * sncm_monitor_samples)
            / sum by (command) (sncm_monitor_samples)
      - alert: SNCMCommandDrift
        expr: sncm:drift_sample_share:by_command >= 0.5
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "Served steering for '{{ $labels.command }}' no longer matches its prior"
          description: >-
            {{ $value | humanizePercentage }} of the steering samples held for command
            '{{ $labels.command }}' are in windows whose Bhattacharyya distance to the prior is above
            the bundle's calibrated threshold, for 5 minutes. The policy is likely doing something
            other than the command (command mismatch) or the input traffic has shifted. Look at
            /dashboard or GET /monitor on a replica.
      - alert: SNCMReplicaDrift
        # One replica drifting alone for long: its traffic share is skewed (sticky sessions, a single
        # agent pinned to it) or it serves another bundle; not a verdict on the model.
        expr: sncm_drift == 1 and on (command) (sncm:drift_sample_share:by_command < 0.5)
        for: 15m
        labels:
          severity: info
        annotations:
          summary: "Replica {{ $labels.instance }} alone flags drift on '{{ $labels.command }}'"
          description: >-
            Only this replica's window for '{{ $labels.command }}' is over its threshold. Check that the
            load balancer spreads agents evenly and that every replica serves the same model
            (sncm_model_info).

  - name: sncm-serving
    rules:
      - alert: SNCMNotReady
        expr: sncm_ready == 0
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "Replica {{ $labels.instance }} has no bundle loaded"
          description: >-
            /v2/health/ready answers 400: the bundle failed to load or verify. See the replica's log
            and sncm_reloads_total{outcome="failed"}.
      - alert: SNCMRequestsRejected
        # A full micro-batcher queue answers 503 with Retry-After; sustained, the replicas are too few.
        expr: |
          sum(rate(sncm_requests_total{outcome="rejected"}[5m]))
            / sum(rate(sncm_requests_total[5m])) > 0.01
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "{{ $value | humanizePercentage }} of frames rejected with 503 (queue full)"
          description: Add replicas (raise the HPA's maxReplicas) or CPUs per replica.
