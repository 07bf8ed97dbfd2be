# promtool test rules docker/prometheus/tests/sncm.test.yml — synthetic series for three replicas.
rule_files:
  - ../rules/sncm.yml
evaluation_interval: 1m

tests:
  # 'left' drifts on two of three full replicas; 'right' only on one; 'straight' never.
  - interval: 1m
    input_series:
      - series: 'sncm_drift{instance="a:8000",command="left"}'
        values: '0 1x20'
      - series: 'sncm_drift{instance="b:8000",command="left"}'
        values: '0 1x20'
      - series: 'sncm_drift{instance="c:8000",command="left"}'
        values: '0x20'
      - series: 'sncm_monitor_passages{instance="a:8000",command="left"}'
        values: '20x20'
      - series: 'sncm_monitor_passages{instance="b:8000",command="left"}'
        values: '20x20'
      - series: 'sncm_monitor_passages{instance="c:8000",command="left"}'
        values: '20x20'
      - series: 'sncm_drift{instance="a:8000",command="right"}'
        values: '0 1x20'
      - series: 'sncm_drift{instance="b:8000",command="right"}'
        values: '0x20'
      - series: 'sncm_drift{instance="c:8000",command="right"}'
        values: '0x20'
      - series: 'sncm_monitor_passages{instance="a:8000",command="right"}'
        values: '20x20'
      - series: 'sncm_monitor_passages{instance="b:8000",command="right"}'
        values: '20x20'
      - series: 'sncm_monitor_passages{instance="c:8000",command="right"}'
        values: '20x20'
      - series: 'sncm_drift{instance="a:8000",command="straight"}'
        values: '0x20'
      - series: 'sncm_monitor_passages{instance="a:8000",command="straight"}'
        values: '20x20'
    promql_expr_test:
      - expr: sncm:drift_sample_share:by_command
        eval_time: 10m
        exp_samples:
          - labels: 'sncm:drift_sample_share:by_command{command="left"}'
            value: 0.6666666666666666
          - labels: 'sncm:drift_sample_share:by_command{command="right"}'
            value: 0.3333333333333333
          - labels: 'sncm:drift_sample_share:by_command{command="straight"}'
            value: 0
    alert_rule_test:
      - eval_time: 4m   # drifting for 3 minutes: pending, not firing
        alertname: SNCMCommandDrift
        exp_alerts: []
      - eval_time: 10m
        alertname: SNCMCommandDrift
        exp_alerts:
          - exp_labels:
              severity: warning
              command: left
            exp_annotations:
              summary: "Command 'left' is not being followed"
              description: >-
                66.67% of the judged passages held for command
                'left' are in windows whose verdict is "not followed" (passages that
                steer unlike every demonstration of the command, or frozen or stalled input), for 5
                minutes. Look at /dashboard or GET /monitor on a replica: its steering and input blocks
                say which.
      - eval_time: 20m
        alertname: SNCMReplicaDrift
        exp_alerts:
          - exp_labels:
              severity: info
              command: right
              instance: a:8000
            exp_annotations:
              summary: "Replica a:8000 alone flags 'right' as not followed"
              description: >-
                Only this replica's verdict for 'right' is "not followed". Check that the
                load balancer spreads agents evenly and that every replica serves the same model
                (sncm_model_info).

  # A replica that just restarted holds few passages and no verdict: it must not outvote the others.
  - interval: 1m
    input_series:
      - series: 'sncm_drift{instance="a:8000",command="left"}'
        values: '1x20'
      - series: 'sncm_drift{instance="b:8000",command="left"}'
        values: '0x20'
      - series: 'sncm_monitor_passages{instance="a:8000",command="left"}'
        values: '20x20'
      - series: 'sncm_monitor_passages{instance="b:8000",command="left"}'
        values: '1x20'
    alert_rule_test:
      - eval_time: 10m
        alertname: SNCMCommandDrift
        exp_alerts:
          - exp_labels:
              severity: warning
              command: left
            exp_annotations:
              summary: "Command 'left' is not being followed"
              description: >-
                95.24% of the judged passages held for command
                'left' are in windows whose verdict is "not followed" (passages that
                steer unlike every demonstration of the command, or frozen or stalled input), for 5
                minutes. Look at /dashboard or GET /monitor on a replica: its steering and input blocks
                say which.

  # Serving: a replica without a bundle, and a queue that rejects 5 % of frames.
  - interval: 1m
    input_series:
      - series: 'sncm_ready{instance="a:8000"}'
        values: '0x10'
      - series: 'sncm_ready{instance="b:8000"}'
        values: '1x10'
      - series: 'sncm_requests_total{instance="b:8000",command="left",outcome="ok"}'
        values: '0+950x10'
      - series: 'sncm_requests_total{instance="b:8000",command="left",outcome="rejected"}'
        values: '0+50x10'
    alert_rule_test:
      - eval_time: 10m
        alertname: SNCMNotReady
        exp_alerts:
          - exp_labels:
              severity: warning
              instance: a:8000
            exp_annotations:
              summary: "Replica a:8000 has no bundle loaded"
              description: >-
                /v2/health/ready answers 400: the bundle failed to load or verify. See the replica's log
                and sncm_reloads_total{outcome="failed"}.
      - eval_time: 10m
        alertname: SNCMRequestsRejected
        exp_alerts:
          - exp_labels:
              severity: warning
            exp_annotations:
              summary: "5% of frames rejected with 503 (queue full)"
              description: Add replicas (raise the HPA's maxReplicas) or CPUs per replica.
