# sncm-serve with Prometheus and Grafana on one machine:
#   SNCM_BUNDLE_DIR=../runs/demo/bundle docker compose -f docker/compose.yaml up --build
#   docker compose -f docker/compose.yaml up --scale sncm=3      # several replicas, each scraped
# Service http://localhost:8000 (the first replica; see ports), Prometheus :9090, Grafana :3000.
name: sncm

services:
  sncm:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: serve
    image: sncm-serve:0.1.0
    init: true
    restart: unless-stopped
    # A range, so --scale sncm=N publishes each replica on its own host port (8000, 8001, ...).
    ports:
      - "${SNCM_HOST_PORT:-8000-8009}:8000"
      # the Open Inference Protocol over gRPC (tritonclient.grpc, KServe clients): host 8100, 8101, ...
      - "${SNCM_GRPC_HOST_PORT:-8100-8109}:8001"
    environment:
      SNCM_BUNDLE: /models/bundle
      SNCM_HOST: 0.0.0.0
      SNCM_PORT: "8000"
      SNCM_GRPC_PORT: "8001"
      # onnxruntime threads = the CPUs given below (cpus), one server process per container.
      SNCM_THREADS: "2"
      SNCM_INTER_OP_THREADS: "1"
      SNCM_MAX_BATCH_SIZE: "32"
      SNCM_MAX_WAIT_MS: "0"
      # Empty: /admin/reload and /monitor/reset answer 403. Set it in the shell or an .env file.
      SNCM_ADMIN_TOKEN: ${SNCM_ADMIN_TOKEN:-}
      SNCM_LOG_LEVEL: info
    volumes:
      - type: bind
        source: ${SNCM_BUNDLE_DIR:-../runs/demo/bundle}
        target: /models/bundle
        read_only: true
      # Put further bundles here to switch to them with POST /admin/reload (docker/README.md).
      - type: bind
        source: ${SNCM_BUNDLES_DIR:-../runs/bundles}
        target: /models/bundles
        read_only: true
        bind:
          create_host_path: true
    cpus: 2
    mem_limit: 1g
    # HEALTHCHECK comes from the image: GET /v2/health/live every 15 s.

  prometheus:
    image: prom/prometheus:v2.53.2
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=7d
      - --web.enable-lifecycle
    ports:
      - "9090:9090"
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./prometheus/rules:/etc/prometheus/rules:ro
      - prometheus-data:/prometheus
    depends_on:
      - sncm
    restart: unless-stopped

  grafana:
    image: grafana/grafana:11.2.0
    environment:
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-admin}
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/sncm.json
      GF_ANALYTICS_REPORTING_ENABLED: "false"
      GF_ANALYTICS_CHECK_FOR_UPDATES: "false"
    ports:
      - "3000:3000"
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    depends_on:
      - prometheus
    restart: unless-stopped

volumes:
  prometheus-data:
  grafana-data:
