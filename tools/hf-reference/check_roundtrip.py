#!/usr/bin/env python3
"""The other direction of the reference tests: folders the C++ runtime wrote, loaded by the Python
libraries. Called by tests/models/hf_reference_test.cc (PeftRoundTrip).

  --policy DIR    a base-model folder written by LlamaModelImpl::SaveFolder (Policy::SaveBase)
  --adapter DIR   a LoRA adapter written by SaveAdapter (what BC and PPO checkpoints hold)
  --expected F    JSON {"sequences", "base_logits", "adapted_logits"} computed by the runtime
  --out F         where to write {"policy_max_logit_diff", "peft_max_logit_diff", ...}

transformers loads the policy folder (AutoModelForCausalLM), PEFT loads the adapter on it
(PeftModel.from_pretrained), and both forward passes are compared with the runtime's logits.
"""
import argparse
import json

import peft
import torch
import transformers


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", required=True)
    ap.add_argument("--adapter", required=True)
    ap.add_argument("--expected", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    with open(args.expected) as f:
        expected = json.load(f)

    model = transformers.AutoModelForCausalLM.from_pretrained(
        args.policy, attn_implementation="eager", dtype=torch.float32).eval()

    def logits(m, ids):
        with torch.no_grad():
            return m(input_ids=torch.tensor([ids])).logits[0].double()

    def max_diff(m, key):
        return max((logits(m, s) - torch.tensor(ref, dtype=torch.float64)).abs().max().item()
                   for s, ref in zip(expected["sequences"], expected[key]))

    result = {"policy_class": type(model).__name__, "policy_max_logit_diff": max_diff(model, "base_logits")}
    adapted = peft.PeftModel.from_pretrained(model, args.adapter).eval()
    config = adapted.peft_config["default"]
    result.update({
        "peft_max_logit_diff": max_diff(adapted, "adapted_logits"),
        "peft_r": config.r,
        "peft_lora_alpha": config.lora_alpha,
        "peft_target_modules": sorted(config.target_modules),
    })
    with open(args.out, "w") as f:
        json.dump(result, f)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
