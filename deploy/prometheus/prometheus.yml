# Prometheus scrape configuration for roadprof's gateway (GET /metrics, OpenMetrics text).
#
#   prometheus --config.file=deploy/prometheus/prometheus.yml
#
# The gateway listens on 127.0.0.1:9650 by default ([gateway.http] listen in
# deploy/roadprof.toml): run Prometheus on the vehicle computer, or make the gateway listen on
# an address Prometheus reaches. One target per vehicle; the `vehicle` label tells them apart on
# a fleet dashboard (deploy/grafana/roadprof.json).
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: roadprof
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:9650"]
        labels:
          vehicle: car
