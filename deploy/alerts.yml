# Prometheus alerting rules for roadside units running `roadctx serve` (scraped at
# http://<unit>:9108/metrics with `job="roadctx"`). Checked with `promtool check rules` in
# the tests (tests/metrics_deploy.rs).
groups:
  - name: roadctx
    rules:
      - alert: RoadctxDown
        expr: up{job="roadctx"} == 0
        for: 2m
        labels: { severity: critical }
        annotations:
          summary: "roadctx on {{ $labels.instance }} does not answer /metrics"
      - alert: RoadctxNoRecords
        expr: rate(roadctx_records_accepted_total[5m]) == 0
        for: 10m
        labels: { severity: major }
        annotations:
          summary: "{{ $labels.instance }} stored no record for 10 minutes (sensors or feeds down?)"
      - alert: RoadctxRejectingRecords
        expr: rate(roadctx_records_rejected_total[5m]) > 0.05 * rate(roadctx_records_received_total[5m])
        for: 10m
        labels: { severity: warning }
        annotations:
          summary: "{{ $labels.instance }} rejects more than 5 % of its records"
      - alert: RoadctxMqttDisconnected
        expr: roadctx_mqtt_connected == 0
        for: 5m
        labels: { severity: major }
        annotations:
          summary: "{{ $labels.instance }} has no MQTT connection: events wait in the outbox"
      - alert: RoadctxRuleSuspended
        expr: roadctx_rules_suspended > 0
        for: 1m
        labels: { severity: major }
        annotations:
          summary: "{{ $labels.instance }}: {{ $value }} rule(s) suspended for exceeding the evaluation budget"
      - alert: RoadctxReloadRefused
        expr: increase(roadctx_rule_reloads_refused_total[15m]) > 0
        labels: { severity: warning }
        annotations:
          summary: "{{ $labels.instance }} refused a rule set; the previous one keeps running"
      - alert: RoadctxLagging
        expr: roadctx_ingest_lag_seconds > 10
        for: 5m
        labels: { severity: warning }
        annotations:
          summary: "{{ $labels.instance }} is {{ $value }} s behind its records"
      - alert: RoadctxSensorFramesSkipped
        expr: rate(roadctx_sensor_frames_skipped_total[5m]) > 0
        for: 5m
        labels: { severity: warning }
        annotations:
          summary: "{{ $labels.instance }} skips sensor frames (see roadctx_sensor_missing_total)"
      - alert: RoadctxMemoryGrowing
        expr: deriv(process_resident_memory_bytes{job="roadctx"}[1h]) > 1048576 / 3600
        for: 6h
        labels: { severity: warning }
        annotations:
          summary: "{{ $labels.instance }}'s memory grows by more than 1 MiB an hour"
