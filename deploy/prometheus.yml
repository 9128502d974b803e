# Prometheus scrape config for a local run of configs/quickstart.yaml (`viper cluster`): the
# learner's /metrics on learner.metrics_port, actor i's on actors.metrics_port_base + i. The
# captioning service that `viper cluster` starts serves none (it passes --metrics-address '');
# a standalone `viper captioner serve` serves 127.0.0.1:9461 by default.
global:
  scrape_interval: 5s
scrape_configs:
  - job_name: viper-learner
    static_configs:
      - targets: ["127.0.0.1:9470"]
  - job_name: viper-actors
    static_configs:
      - targets: ["127.0.0.1:9480", "127.0.0.1:9481"]
  - job_name: viper-captioner
    static_configs:
      - targets: ["127.0.0.1:9461"]
