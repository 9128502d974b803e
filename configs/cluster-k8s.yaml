# The run config for Kubernetes (deploy/k8s/viper.yaml mounts it as /etc/viper/run.yaml):
# configs/quickstart.yaml's shape with the paper's PPO settings and the network keys set for
# pods on different machines.
#   kubectl create configmap viper-run --from-file=run.yaml=configs/cluster-k8s.yaml
run:
  name: cluster-ppo
  dir: /var/lib/viper/runs
  seed: 1
  threads: 4
  bind: 0.0.0.0            # listen on the pod's interfaces (default 127.0.0.1)
policy:
  base: /models/policy
  init: /models/policy
  normalisation: token_mean
  perception: caption
captioner:
  model: /models/captioner
  host: viper-captioner     # the Service below
  port: 50071
  max_batch: 16
  max_wait_ms: 5
learner:
  host: viper-learner-0.viper-learner   # rank 0 (LearnerService + c10d store on port + 1)
  port: 50070
  ranks: 2
  updates: 1000
  steps_per_update: 400
  max_policy_lag: 1
  checkpoint_every: 5
  keep_checkpoints: 3
  metrics_port: 9470
ppo:
  epochs: 4
  minibatch_size: 250
  clip: 0.2
  entropy_coef: 0.01
  value_coef: 0.5
  max_grad_norm: 0.5
  gamma: 0.99
  lambda: 0.99
  learning_rate: 0.0001
actors:
  count: 8                  # = the actor StatefulSet's replicas (pacing divides the update by it)
  envs_per_actor: 8
  split: train
  metrics_port_base: 9480   # the pods pass --metrics-port 9480 (one port per pod)
env:
  episode_cap: 30
  image_size: 300
  seed: 20250101
