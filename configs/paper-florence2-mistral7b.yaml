# The paper's settings (METHOD.md) for a GPU cluster: frozen Florence-2-base captions
# ("<DETAILED_CAPTION>", greedy, repetition penalty 1.08, no-repeat-ngram 3), Mistral-7B with LoRA
# r 32 / alpha 16 on q,k,v,o, token-normalised scores, PPO 4 epochs x minibatch 250 on 400 steps per
# update, clip 0.2, entropy 0.01, value 0.5, grad-norm 0.5, gamma = lambda = 0.99, lr 1e-4,
# episode cap 30, ~5e5 env steps (1250 updates). Point the folders at local Hugging Face downloads;
# BC first: `viper learner bc --policy /models/Mistral-7B-v0.1 --train-base no --lr 1e-4 --batch 2`.
run:
  name: paper-florence2-mistral7b
  dir: runs
  seed: 1
  threads: 4
policy:
  base: /models/Mistral-7B-v0.1              # config.json + model*.safetensors + tokenizer
  init: runs/paper-bc/best                   # the BC adapter (adapter_config.json names the base)
  normalisation: token_mean
  perception: caption
  device: cuda                               # learner ranks and actors (rank r uses GPU r % count)
  dtype: bfloat16
captioner:
  model: /models/Florence-2-base             # native transformers layout
  device: cuda
  port: 50071
  max_batch: 32
  max_wait_ms: 5
learner:
  port: 50070
  ranks: 4                                   # 4 x H100 in the paper
  backend: nccl                              # c10d NCCL (needs a CUDA build); gloo on CPUs
  updates: 1250
  steps_per_update: 400
  max_policy_lag: 1
  checkpoint_every: 10
  keep_checkpoints: 5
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
  count: 16
  envs_per_actor: 8
  split: train
  metrics_port_base: 9480
env:
  episode_cap: 30
  image_size: 300
  seed: 20250101
