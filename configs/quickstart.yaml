# The quickstart's PPO run on the embedded default: the BC policy (tiny Llama, trained by
# scripts/quickstart.sh) reading captions of the tiny Florence-2 captioner, 2 actors x 4 envs,
# one learner rank on this machine. `viper cluster --config configs/quickstart.yaml`.
run:
  name: quickstart-ppo
  dir: runs
  seed: 1
  threads: 1            # torch threads per process; the processes share the cores
policy:
  base: runs/quickstart/bc/best   # BC trained the tiny base too: the folder holds base + adapter
  init: runs/quickstart/bc/best
  normalisation: token_mean
  # Actors sample from softmax(scores / 0.5), and PPO trains that policy; greedy eval ignores it.
  # From the quickstart BC policy (greedy 0.53): 3 runs at 0.5 ended at 0.59-0.60, 2 at 1.0 at 0.57, 0.61.
  temperature: 0.5
  perception: caption
captioner:
  model: runs/captioner
  port: 50071
  max_batch: 16
  max_wait_ms: 5
learner:
  port: 50070
  ranks: 1
  updates: 20
  # Lockstep: each update learns from exactly 20 episodes (10 per actor, ~400 steps, the paper's
  # batch), all acted by the version before it, so the same seeds give the same PPO run on any
  # machine; only the time differs.
  lockstep: true
  episodes_per_update: 20
  max_policy_lag: 0
  checkpoint_every: 2
  keep_checkpoints: 3
  metrics_port: 9470
ppo:
  epochs: 2             # the learner's update is most of the CPU; 2 epochs leave more for acting
  minibatch_size: 100
  clip: 0.2
  entropy_coef: 0.01
  value_coef: 0.5
  max_grad_norm: 0.5
  gamma: 0.99
  lambda: 0.99
  learning_rate: 0.002
  target_kl: 0.01
  # A KL penalty towards the BC policy: without it PPO lowered strong BC policies in greedy play
  # (0.70 -> 0.66 here, 0.79 -> 0.73-0.75); with 0.2, 0.72 / 0.74 (ckpt 20 / 18) from 0.70.
  reference_kl_coef: 0.2
actors:
  count: 2
  envs_per_actor: 4
  split: train
  metrics_port_base: 9480
env:
  episode_cap: 30
  image_size: 300
  seed: 20250101
