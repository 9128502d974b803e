# CI smoke variant of quickstart.yaml: same pipeline, minutes instead of a quarter hour.
run:
  name: quickstart-smoke-ppo
  dir: runs
  seed: 1
  threads: 1            # torch threads per process; the processes share the cores
policy:
  base: runs/quickstart-smoke/bc/best   # BC trained the tiny base too: the folder holds base + adapter
  init: runs/quickstart-smoke/bc/best
  normalisation: token_mean
  # Actors sample from softmax(scores / 0.5), and PPO trains that policy; greedy eval ignores it.
  # From the quickstart BC policy (greedy 0.53): 3 runs at 0.5 ended at 0.59-0.60, 2 at 1.0 at 0.57, 0.61.
  temperature: 0.5
  perception: caption
captioner:
  model: runs/quickstart-smoke/captioner
  port: 50171
  max_batch: 16
  max_wait_ms: 5
learner:
  port: 50170
  ranks: 1
  updates: 2
  lockstep: true          # as the quickstart: the same seeds give the same run on any machine
  episodes_per_update: 2
  max_policy_lag: 0
  checkpoint_every: 2
  keep_checkpoints: 3
  metrics_port: 0
ppo:
  epochs: 1
  minibatch_size: 40
  clip: 0.2
  entropy_coef: 0.01
  value_coef: 0.5
  max_grad_norm: 0.5
  gamma: 0.99
  lambda: 0.99
  learning_rate: 0.0003
actors:
  count: 2
  envs_per_actor: 4
  split: train
  metrics_port_base: 0
env:
  episode_cap: 30
  image_size: 300
  seed: 20250101
