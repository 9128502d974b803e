#!/usr/bin/env python3
"""Writes a tiny random Florence-2 in transformers' native layout
(Florence2ForConditionalGeneration) with what transformers computes on it, for
tests/models/hf_reference_florence2_test.cc. CPU, float32, eager attention, fixed seeds; runs in
a few seconds.

Layout of OUT_DIR:
  florence2_native/config.json, model.safetensors, generation_config.json: save_pretrained
  florence2_native/preprocessor_config.json: CLIPImageProcessor (Florence-2's native processor)
  florence2_native/reference.json: inputs, generation settings and the reference numbers

reference.json:
  pixel_values [B, 3, H, W]     already normalised (what the model consumes)
  text_ids, text_mask [B, T]    the prompts as our Encode takes them: `<s> … </s>`, right-padded
                                with pad_token_id; transformers got [<image> × N ; text_ids] and
                                the mask [1 × N ; text_mask] (what Florence2Processor builds)
  image_token_id, num_image_tokens
  vision_features [B, h*w, C]   the DaViT's last stage (row-major tokens), for diagnosis
  image_tokens [B, N, d_model]  get_image_features(pixel_values).pooler_output (projector output)
  encoder_hidden [B, N + T, d]  encoder last hidden state (padded positions included)
  decoder_ids [B, U]            a fixed teacher-forcing decoder input (starts with decoder_start)
  logits [B, U, V]              model(input_ids, pixel_values, attention_mask, decoder_input_ids)
  generation_config             model.generation_config as transformers derived it from config.json
  generation[name]              {settings: every generate() argument used, sequences: raw output
                                (decoder_start first, pad after EOS), ids: per row without
                                decoder_start, cut before the first EOS}

Usage: florence2_reference.py OUT_DIR
"""
# No original-layout case: transformers 5.27 ships only the native Florence2 classes (no converter); the microsoft layout is hub remote code (trust_remote_code), unreachable offline.
import json
import os
import sys
import time

import torch

import transformers

SEED = 3  # with the weight scales below: varied generations, one row of each ends with EOS
IMAGE_H, IMAGE_W = 64, 96  # non-square: row/column embeddings and the window padding both act
VOCAB = 300
IMAGE_TOKEN_ID = VOCAB - 1  # inside the vocabulary: transformers embeds the placeholder first
D_MODEL = 48
MAX_NEW_TOKENS = 20

VISION = dict(
    depths=[1, 1, 2, 1],
    embed_dim=[8, 16, 24, 32],
    num_heads=[2, 2, 4, 4],
    num_groups=[2, 4, 4, 8],  # differ from num_heads, so the two attentions cannot be confused
    # Stage maps 16x24, 8x12, 4x6, 2x3: every stage pads both bottom and right to multiples of 5.
    window_size=5,
    projection_dim=D_MODEL,
    max_temporal_embeddings=16,
    max_position_embeddings=10,
    drop_path_rate=0.1,  # training only
)
TEXT = dict(
    vocab_size=VOCAB,
    d_model=D_MODEL,
    encoder_layers=2,
    decoder_layers=2,
    encoder_attention_heads=4,
    decoder_attention_heads=4,
    encoder_ffn_dim=96,
    decoder_ffn_dim=96,
    max_position_embeddings=64,
    bos_token_id=0,
    pad_token_id=1,
    eos_token_id=2,
    decoder_start_token_id=2,
    forced_eos_token_id=2,
)

# Prompts of different lengths (the first right-padded): the encoder's key-padding mask acts.
PROMPTS = [
    [0, 17, 42, 5, 9, 33, 2],
    [0, 100, 7, 250, 12, 80, 3, 44, 61, 2],
]
DECODER_IDS = [2, 0, 11, 57, 200, 3, 9, 150, 42, 8, 77, 2]

# Generation settings; each run passes every one of them to generate() explicitly.
COMMON = dict(
    max_new_tokens=MAX_NEW_TOKENS,
    do_sample=False,
    decoder_start_token_id=2,
    bos_token_id=0,
    eos_token_id=2,
    pad_token_id=1,
    forced_bos_token_id=0,  # Florence-2's setting
    forced_eos_token_id=2,
    length_penalty=1.0,
    use_cache=True,
)
GENERATIONS = {
    "greedy": dict(COMMON, num_beams=1, repetition_penalty=1.0, no_repeat_ngram_size=0),
    # The paper's captioning settings; early_stopping is the default generate() applies (False).
    "beam3": dict(COMMON, num_beams=3, repetition_penalty=1.08, no_repeat_ngram_size=3),
    # The same with early_stopping=True (GenerationOptions' default on the C++ side).
    "beam3_early_stopping": dict(COMMON, num_beams=3, repetition_penalty=1.08,
                                 no_repeat_ngram_size=3, early_stopping=True),
}


def build_model():
    torch.manual_seed(SEED)
    vision = transformers.Florence2VisionConfig(**VISION)
    text = transformers.BartConfig(**TEXT)
    config = transformers.Florence2Config(vision_config=vision.to_dict(),
                                          text_config=text.to_dict(), image_token_id=IMAGE_TOKEN_ID)
    config._attn_implementation = "eager"
    model = transformers.Florence2ForConditionalGeneration(config)
    model.config._attn_implementation = "eager"
    model.model.vision_tower.config._attn_implementation = "eager"
    model.model.language_model.config._attn_implementation = "eager"
    # transformers' init (std 0.02, LayerNorms 1/0, zero biases) leaves most of the network an
    # identity; re-drawn weights make every tensor matter: matrices N(0, 1/fan_in), LayerNorm
    # weights 1 + N(0, 0.1²), every bias N(0, 0.1²), embeddings with O(1) logits.
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("bias"):
                p.copy_(0.1 * torch.randn_like(p))
            elif "norm" in name:
                p.copy_(1.0 + 0.1 * torch.randn_like(p))
            elif name.endswith("shared.weight"):
                p.copy_(0.45 * torch.randn_like(p))
            elif "embed_positions" in name:  # BART: large, so outputs don't just repeat the input
                p.copy_(3.0 * torch.randn_like(p))
            elif "embed" in name:  # the projector's 2D row/column tables
                p.copy_(0.5 * torch.randn_like(p))
            else:
                fan_in = p[0].numel()
                p.copy_(torch.randn_like(p) / fan_in ** 0.5)
        # A larger EOS row (tied: also the decoder_start input), so some rows end before the limit.
        model.model.language_model.shared.weight[TEXT["eos_token_id"]].mul_(1.5)
    return model.eval()


def inputs(model):
    g = torch.Generator().manual_seed(SEED + 1)
    pixel_values = torch.randn(len(PROMPTS), 3, IMAGE_H, IMAGE_W, generator=g)
    T = max(len(p) for p in PROMPTS)
    text_ids = torch.tensor([p + [TEXT["pad_token_id"]] * (T - len(p)) for p in PROMPTS])
    text_mask = torch.tensor([[1] * len(p) + [0] * (T - len(p)) for p in PROMPTS])
    with torch.no_grad():
        n_image = model.model.get_image_features(pixel_values).pooler_output.shape[1]
    B = len(PROMPTS)
    input_ids = torch.cat([torch.full((B, n_image), IMAGE_TOKEN_ID), text_ids], 1)
    attention_mask = torch.cat([torch.ones(B, n_image, dtype=torch.long), text_mask], 1)
    return pixel_values, text_ids, text_mask, input_ids, attention_mask, n_image


def strip(row, eos):
    out = []
    for tok in row[1:]:
        if tok == eos:
            break
        out.append(tok)
    return out


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    start = time.time()
    folder = os.path.join(sys.argv[1], "florence2_native")
    os.makedirs(folder, exist_ok=True)
    model = build_model()
    pixel_values, text_ids, text_mask, input_ids, attention_mask, n_image = inputs(model)
    B = len(PROMPTS)
    decoder_ids = torch.tensor([DECODER_IDS] * B)
    with torch.no_grad():
        vision = model.model.vision_tower(pixel_values).last_hidden_state  # [B, C, h, w]
        image_tokens = model.model.get_image_features(pixel_values).pooler_output
        out = model(input_ids=input_ids, pixel_values=pixel_values, attention_mask=attention_mask,
                    decoder_input_ids=decoder_ids)
    ref = {
        "pixel_values": pixel_values.tolist(),
        "text_ids": text_ids.tolist(),
        "text_mask": text_mask.tolist(),
        "image_token_id": IMAGE_TOKEN_ID,
        "num_image_tokens": n_image,
        "feature_height": vision.shape[2],
        "feature_width": vision.shape[3],
        "vision_features": vision.flatten(2).transpose(1, 2).tolist(),
        "image_tokens": image_tokens.tolist(),
        "encoder_hidden": out.encoder_last_hidden_state.tolist(),
        "decoder_ids": decoder_ids.tolist(),
        "logits": out.logits.tolist(),
        "generation_config": model.generation_config.to_diff_dict(),
        "generation": {},
    }
    # The model's generation config leaves early_stopping unset (None); generate() then applies the
    # global default (False). Recorded as the effective value.
    default_early_stopping = model.generation_config.early_stopping
    if default_early_stopping is None:
        default_early_stopping = transformers.GenerationConfig()._get_default_generation_params()[
            "early_stopping"]
    for name, settings in GENERATIONS.items():
        settings = dict(settings)
        settings.setdefault("early_stopping", default_early_stopping)
        with torch.no_grad():
            seq = model.generate(input_ids=input_ids, pixel_values=pixel_values,
                                 attention_mask=attention_mask, **settings)
        rows = seq.tolist()
        ids = [strip(r, settings["eos_token_id"]) for r in rows]
        ref["generation"][name] = {"settings": settings, "sequences": rows, "ids": ids}
        print(f"{name}: generated lengths {[len(i) for i in ids]} (a forced EOS gives "
              f"{MAX_NEW_TOKENS - 1}): {ids}")
    # A reference worth having: generations that neither stop at once nor all run to the limit.
    for name, gen in ref["generation"].items():
        lengths = [len(i) for i in gen["ids"]]
        assert min(lengths) >= 10, f"{name}: generations too short: {gen['ids']}"
        assert min(lengths) < MAX_NEW_TOKENS - 1, f"{name}: no row ends with EOS: {gen['ids']}"

    model.save_pretrained(folder, safe_serialization=True)
    processor = transformers.CLIPImageProcessor(
        size={"height": IMAGE_H, "width": IMAGE_W}, do_center_crop=False, do_resize=True,
        image_mean=[0.485, 0.456, 0.406], image_std=[0.229, 0.224, 0.225])
    processor.save_pretrained(folder)
    with open(os.path.join(folder, "reference.json"), "w") as f:
        json.dump(ref, f)
    print(f"wrote {folder} in {time.time() - start:.1f} s")


if __name__ == "__main__":
    main()
