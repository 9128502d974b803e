#!/usr/bin/env python3
"""Writes small random models as Hugging Face folders, with what the Python reference libraries
(transformers, PEFT, Captum) compute on them, for the C++ runtime's reference tests
(tests/models/hf_reference_test.cc). CPU, float32, deterministic (fixed seeds).

Layout of OUT (default build/hf_reference):
  <case>/config.json, model.safetensors      save_pretrained of the transformers model
  <case>/adapter/                            PEFT save_pretrained (lora case)
  <case>/value_head.safetensors              the critic, in the runtime's key layout (lora case)
  <case>/reference.json                      inputs and the reference numbers
  shapes/<name>/config.json (+ tokenizer)    the real models' configs, no weights
  shapes/<name>/reference.json               parameter count, tensor names and shapes (meta device)

Usage: make_reference.py [OUT]        (scripts/test.sh runs it before ctest)
"""
import json
import math
import os
import shutil
import sys

import torch

import captum.attr
import peft
import safetensors.torch
import sentencepiece
import tokenizers
import transformers

# A prompt and candidate actions in token ids; the vocabularies are random, only lengths matter.
# The second prompt is longer than the Mistral case's sliding window (8) and than the llama3
# case's original context (32), so both features act.
PROMPTS = [
    [1, 17, 42, 5, 9, 33, 61, 7, 12, 80, 3, 44],
    [1] + [(7 * i + 3) % 90 + 4 for i in range(40)],
]
CANDIDATES = [
    [[25, 26], [25, 27, 28], [25, 26, 29, 30], [50]],
    [[11, 12, 13], [11, 12, 14], [60, 61], [8, 9, 10, 11, 12]],
]
SEQUENCES = [PROMPTS[0], PROMPTS[1] + [70, 71, 72]]
VOCAB = 96


def tiny_llama_config(**overrides):
    base = dict(vocab_size=VOCAB, hidden_size=64, intermediate_size=112, num_hidden_layers=2,
                num_attention_heads=4, num_key_value_heads=2, max_position_embeddings=256,
                rms_norm_eps=1e-6, bos_token_id=1, eos_token_id=2, attn_implementation="eager")
    base.update(overrides)
    return base


CASES = {
    # GQA (4 query heads, 2 KV heads), tied embeddings.
    "llama_tied": ("llama", tiny_llama_config(tie_word_embeddings=True)),
    # Untied, Llama-3-style RoPE scaling with a short original context.
    "llama3_untied": ("llama", tiny_llama_config(
        tie_word_embeddings=False, rope_theta=500000.0,
        rope_scaling={"rope_type": "llama3", "factor": 8.0, "low_freq_factor": 1.0,
                      "high_freq_factor": 4.0, "original_max_position_embeddings": 32})),
    # Sliding window (8) shorter than the second prompt (41 tokens).
    "mistral_sw": ("mistral", tiny_llama_config(sliding_window=8, tie_word_embeddings=False)),
}


def build_model(kind, config_kwargs, seed):
    torch.manual_seed(seed)
    attn = config_kwargs.pop("attn_implementation")
    if kind == "llama":
        config = transformers.LlamaConfig(**config_kwargs)
        model = transformers.LlamaForCausalLM(config)
    else:
        config = transformers.MistralConfig(**config_kwargs)
        model = transformers.MistralForCausalLM(config)
    model.config._attn_implementation = attn
    # transformers initialises RMSNorm weights to 1; random ones test that they are read. Query and
    # key weights 8x transformers' init (std 0.16) make attention peaked, so that positions (RoPE,
    # its scaling, the window) move the logits well past the 1e-4 bar when they are wrong.
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "norm" in name:
                p.copy_(1.0 + 0.1 * torch.randn_like(p))
            elif "q_proj" in name or "k_proj" in name:
                p.mul_(8.0)
    return model.eval()


def sequence_logits(model, ids):
    with torch.no_grad():
        return model(input_ids=torch.tensor([ids])).logits[0]


def candidate_logprobs(model, prompt, candidates):
    """Per candidate: the sum and the token mean of log p(candidate tokens | prompt), each
    prompt + candidate run as its own sequence (the definition the scorer implements)."""
    sums, means = [], []
    for cand in candidates:
        logits = sequence_logits(model, prompt + cand)
        logp = torch.log_softmax(logits.double(), dim=-1)
        total = sum(logp[len(prompt) - 1 + i, tok].item() for i, tok in enumerate(cand))
        sums.append(total)
        means.append(total / len(cand))
    return sums, means


def reference_numbers(model):
    out = {
        "sequences": SEQUENCES,
        "logits": [sequence_logits(model, s).tolist() for s in SEQUENCES],
        "prompts": PROMPTS,
        "candidates": CANDIDATES,
        "sum": [],
        "mean": [],
    }
    for prompt, cands in zip(PROMPTS, CANDIDATES):
        s, m = candidate_logprobs(model, prompt, cands)
        out["sum"].append(s)
        out["mean"].append(m)
    return out


def write_json(path, obj):
    with open(path, "w") as f:
        json.dump(obj, f)


def make_base_case(out, name, kind, config_kwargs, seed):
    model = build_model(kind, dict(config_kwargs), seed)
    folder = os.path.join(out, name)
    model.save_pretrained(folder, safe_serialization=True)
    write_json(os.path.join(folder, "reference.json"), reference_numbers(model))
    return model


class ValueHead(torch.nn.Module):
    """The runtime's critic: hidden -> width -> width -> 1 with ReLUs, keys value_head.fc1/fc2/out."""

    def __init__(self, hidden, width):
        super().__init__()
        self.fc1 = torch.nn.Linear(hidden, width)
        self.fc2 = torch.nn.Linear(width, width)
        self.out = torch.nn.Linear(width, 1)

    def forward(self, h):
        return self.out(torch.relu(self.fc2(torch.relu(self.fc1(h))))).squeeze(-1)


def make_lora_case(out, seed):
    """PEFT LoRA on the tied Llama (r 4, alpha 8, q/k/v/o, non-zero B), a value head, and
    Captum's integrated gradients of a candidate's log-prob w.r.t. the prompt embeddings."""
    folder = os.path.join(out, "llama_lora")
    base = build_model("llama", tiny_llama_config(tie_word_embeddings=True), seed)
    base.save_pretrained(os.path.join(folder, "base"), safe_serialization=True)
    lora = peft.LoraConfig(r=4, lora_alpha=8, lora_dropout=0.0, bias="none", task_type="CAUSAL_LM",
                           target_modules=["q_proj", "k_proj", "v_proj", "o_proj"])
    model = peft.get_peft_model(base, lora)
    torch.manual_seed(seed + 1)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "lora_A" in name or "lora_B" in name:
                p.copy_(0.2 * torch.randn_like(p))
    model.eval()
    model.save_pretrained(os.path.join(folder, "adapter"))
    ref = reference_numbers(model)

    torch.manual_seed(seed + 2)
    head = ValueHead(64, 32)
    safetensors.torch.save_file(
        {f"value_head.{k}": v.contiguous() for k, v in head.state_dict().items()},
        os.path.join(folder, "value_head.safetensors"),
        metadata={"format": "pt", "hidden_size": "64", "width": "32"})
    with torch.no_grad():
        values = []
        for prompt in PROMPTS:
            hidden = model(input_ids=torch.tensor([prompt]), output_hidden_states=True).hidden_states[-1]
            values.append(head(hidden[0, -1]).item())
    ref["values"] = values

    # IG of log p(candidate 1 | prompt 0) (sum over its tokens) w.r.t. the prompt's embeddings.
    prompt, cand = PROMPTS[0], CANDIDATES[0][1]
    ids = torch.tensor([prompt + cand])
    embed = model.get_input_embeddings()
    prompt_embeds = embed(torch.tensor([prompt])).detach()
    cand_embeds = embed(torch.tensor([cand])).detach()

    def candidate_logprob(pe):
        n = pe.shape[0]
        full = torch.cat([pe, cand_embeds.expand(n, -1, -1)], dim=1)
        logp = torch.log_softmax(model(inputs_embeds=full).logits, dim=-1)
        rows = torch.arange(len(prompt) - 1, len(prompt) - 1 + len(cand))
        return logp[:, rows, torch.tensor(cand)].sum(dim=1)

    ig = captum.attr.IntegratedGradients(candidate_logprob)
    attr, delta = ig.attribute(prompt_embeds, baselines=torch.zeros_like(prompt_embeds),
                               n_steps=50, method="gausslegendre", return_convergence_delta=True)
    ref["ig"] = {"prompt": 0, "candidate": 1, "n_steps": 50, "method": "gausslegendre",
                 "attribution": attr[0].tolist(), "delta": delta.item(),
                 "f_input": candidate_logprob(prompt_embeds).item(),
                 "f_baseline": candidate_logprob(torch.zeros_like(prompt_embeds)).item()}
    del ids
    write_json(os.path.join(folder, "reference.json"), ref)


# The real shapes, no weights: configs as transformers writes them, and the tensors a meta-device
# model holds.
REAL_SHAPES = {
    "mistral-7b-v0.1": lambda: transformers.MistralConfig(),  # its defaults are Mistral-7B-v0.1
    "llama-3.2-1b": lambda: transformers.LlamaConfig(
        vocab_size=128256, hidden_size=2048, intermediate_size=8192, num_hidden_layers=16,
        num_attention_heads=32, num_key_value_heads=8, head_dim=64,
        max_position_embeddings=131072, rms_norm_eps=1e-5, rope_theta=500000.0,
        rope_scaling={"rope_type": "llama3", "factor": 32.0, "low_freq_factor": 1.0,
                      "high_freq_factor": 4.0, "original_max_position_embeddings": 8192},
        tie_word_embeddings=True, bos_token_id=128000, eos_token_id=128001),
}


def florence2_base_config():
    """microsoft/Florence-2-base's shapes in transformers' native classes: DaViT (1,1,9,1) x
    (128..1024), window 12, projection 768; BART 6 + 6 layers of width 768, 12 heads, FFN 3072,
    vocabulary 51328 (the native checkpoints' size; <image> = 51289)."""
    return transformers.Florence2Config(
        vision_config=dict(projection_dim=768),
        text_config=dict(vocab_size=51328, d_model=768, encoder_layers=6, decoder_layers=6,
                         encoder_attention_heads=12, decoder_attention_heads=12,
                         encoder_ffn_dim=3072, decoder_ffn_dim=3072, max_position_embeddings=1024),
        image_token_id=51289)


def make_florence2_shapes(out):
    folder = os.path.join(out, "shapes", "florence-2-base")
    config = florence2_base_config()
    config.save_pretrained(folder)
    with torch.device("meta"):
        model = transformers.Florence2ForConditionalGeneration(config)
    # Tied aliases (encoder/decoder embed_tokens, lm_head = language_model.shared) are one tensor,
    # which save_pretrained writes once under its first name; the saved temporal table is a buffer.
    seen, tensors = set(), []
    for k, v in model.state_dict(keep_vars=True).items():
        if id(v) not in seen:
            seen.add(id(v))
            tensors.append([k, list(v.shape)])
    count = sum(math.prod(shape) for _, shape in tensors)
    write_json(os.path.join(folder, "reference.json"),
               {"parameters": count, "tensors": tensors, "tied": False,
                "trainable_parameters": sum(p.numel() for p in model.parameters())})


def make_shapes(out, vocab_dir, strings_file):
    make_florence2_shapes(out)
    for name, make_config in REAL_SHAPES.items():
        folder = os.path.join(out, "shapes", name)
        config = make_config()
        config.save_pretrained(folder)
        with torch.device("meta"):
            model = transformers.AutoModelForCausalLM.from_config(config)
        tensors = [[k, list(v.shape)] for k, v in model.state_dict().items()]
        count = sum(p.numel() for p in model.parameters())
        write_json(os.path.join(folder, "reference.json"),
                   {"parameters": count, "tensors": tensors,
                    "tied": bool(config.tie_word_embeddings)})
    # Mistral-7B-v0.1's tokenizer files as transformers writes them from the genuine
    # tokenizer.model (mistral-common's v1): AutoTokenizer converts a folder holding tokenizer.model
    # and tokenizer_config.json, as it does for the published checkpoint. Beside them, the ids the
    # `tokenizers` library and sentencepiece give every fixture string.
    spm_model = os.path.join(vocab_dir, "mistral_v1", "tokenizer.model")
    folder = os.path.join(out, "shapes", "mistral-7b-v0.1")
    source = os.path.join(out, "shapes", "mistral-7b-v0.1-spm")
    os.makedirs(source, exist_ok=True)
    shutil.copy(spm_model, os.path.join(source, "tokenizer.model"))
    write_json(os.path.join(source, "tokenizer_config.json"), {
        "tokenizer_class": "LlamaTokenizer", "legacy": True, "add_bos_token": True,
        "add_eos_token": False, "bos_token": "<s>", "eos_token": "</s>", "unk_token": "<unk>"})
    transformers.AutoTokenizer.from_pretrained(source).save_pretrained(folder)
    fast = tokenizers.Tokenizer.from_file(os.path.join(folder, "tokenizer.json"))
    spm = sentencepiece.SentencePieceProcessor(model_file=spm_model)
    with open(strings_file) as f:
        strings = json.load(f)["strings"]
    cases = [{"text": t, "ids": fast.encode(t).ids, "spm_ids": [spm.bos_id()] + spm.encode(t)}
             for t in strings]
    write_json(os.path.join(folder, "tokenizer_reference.json"), {
        "reference": f"tokenizers {tokenizers.__version__} on the tokenizer.json above",
        "differ_from_sentencepiece": sum(c["ids"] != c["spm_ids"] for c in cases),
        "cases": cases})


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "build/hf_reference"
    vocab_dir = sys.argv[2] if len(sys.argv) > 2 else "build/test_vocabs"
    torch.set_num_threads(1)
    os.makedirs(out, exist_ok=True)
    for i, (name, (kind, cfg)) in enumerate(CASES.items()):
        make_base_case(out, name, kind, cfg, seed=100 + i)
    make_lora_case(out, seed=200)
    make_shapes(out, vocab_dir, os.path.join(os.path.dirname(__file__), "..", "..", "tests",
                                             "fixtures", "tokenizers", "strings.json"))
    with open(os.path.join(out, "VERSIONS"), "w") as f:
        f.write(f"torch {torch.__version__}\ntransformers {transformers.__version__}\n"
                f"peft {peft.__version__}\ncaptum {captum.__version__}\n")
    print(f"hf-reference: wrote {out}")


if __name__ == "__main__":
    main()
