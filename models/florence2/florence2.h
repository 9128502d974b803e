// Florence-2 (Xiao et al. 2023): DaViT vision tower + multi-modal projector + BART encoder-decoder,
// loading and saving the native transformers layout (Florence2ForConditionalGeneration).
//
// Native tensor names (prefix model.):
//   vision_tower.…                                   see davit.h
//   multi_modal_projector.image_projection.weight    [projection_dim, C_last] (nn.Linear, no bias;
//                                                    the original layout stores its transpose)
//   multi_modal_projector.image_proj_norm.{weight,bias}
//   multi_modal_projector.image_position_embed.{row,column}_embeddings.weight  [50, C/2], [50, C - C/2]
//   multi_modal_projector.visual_temporal_embed.pos_idx_to_embed  [100, C] (a fixed buffer; computed
//                                                    when absent)
//   language_model.shared.weight                     [vocab, d_model] (also the LM head: tied)
//   language_model.{encoder,decoder}.embed_positions.weight  [max_position_embeddings + 2, d_model]
//   language_model.{encoder,decoder}.layernorm_embedding.{weight,bias}
//   language_model.encoder.layers.{i}.self_attn.{q,k,v,out}_proj.{weight,bias},
//     self_attn_layer_norm, fc1, fc2, final_layer_norm
//   language_model.decoder.layers.{i}.…the same + encoder_attn.{q,k,v,out}_proj, encoder_attn_layer_norm
// A checkpoint in the original microsoft remote-code names (vision_tower.convs.0.proj.weight, …,
// language_model.model.…, image_projection) saved as safetensors loads too (Florence2OriginalName).
//
// Semantics (transformers): image tokens = LN(([mean ; tokens] + pos2d + temporal[0]) · Wᵀ); the
// BART encoder runs over [image tokens ; text embeddings] with positions 0.. (table index + 2),
// layernorm_embedding, post-LN layers, and a key-padding mask; the decoder adds causal self-attention
// and cross-attention; logits = hidden · sharedᵀ (+ final_logits_bias, zero unless loaded).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <torch/torch.h>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "models/florence2/davit.h"
#include "models/florence2/florence2_config.h"
#include "models/generation/generation.h"
#include "models/core/kv_cache.h"

namespace viper::models {

class Florence2Stepper;

class Florence2ModelImpl : public torch::nn::Module {
 public:
  // Loads config.json (+ preprocessor_config.json when present) and model.safetensors (or a sharded
  // index) from `dir`, converting to `dtype` on `device`. A missing tensor or a wrong shape is an
  // error naming the tensor and the file.
  static absl::StatusOr<std::shared_ptr<Florence2ModelImpl>> FromFolder(const std::string& dir,
                                                                        torch::Device device = torch::kCPU,
                                                                        torch::ScalarType dtype = torch::kFloat32);
  // Random weights for tests (normal std 0.02; LayerNorm weights 1 + N(0, 0.02²)), float32 on the CPU.
  static std::shared_ptr<Florence2ModelImpl> Random(const Florence2Config& config, uint64_t seed);
  // Writes config.json + model.safetensors in the native layout (what FromFolder and transformers
  // read). Fails if a non-zero final_logits_bias was loaded (the native layout has none).
  absl::Status SaveFolder(const std::string& dir) const;

  const Florence2Config& config() const { return config_; }
  torch::Device device() const;
  torch::ScalarType dtype() const;
  // Parameters are frozen (requires_grad false) after loading; true makes all of them trainable.
  void SetTrainable(bool trainable);
  // (native name, tensor) of every weight SaveFolder writes; the tensors share storage with the model.
  std::vector<std::pair<std::string, torch::Tensor>> NamedTensors() const;

  // pixels [B, 3, H, W], already normalised -> image tokens [B, 1 + h * w, d_model] (577 at 768 for
  // the base layout). `stages` (optional) receives every DaViT stage's output.
  torch::Tensor EncodeImage(const torch::Tensor& pixels, std::vector<DaViTFeatures>* stages = nullptr);
  // The projector alone, over the last stage's features.
  torch::Tensor ProjectImageFeatures(const DaViTFeatures& features);

  struct EncoderOutput {
    torch::Tensor hidden;  // [B, S, d_model], S = image tokens + text tokens
    torch::Tensor mask;    // bool [B, S]: true for image tokens and real text tokens
  };
  // The BART encoder over [image tokens ; text embeddings]. text_ids [B, T] are the prompt as the
  // processor tokenises it (`<s> … </s>`, without `<image>` placeholders); text_mask [B, T] (any
  // integer or bool dtype; undefined = all real) marks real tokens, right padding.
  EncoderOutput Encode(const torch::Tensor& pixels, const torch::Tensor& text_ids, const torch::Tensor& text_mask = {});
  // The same with image tokens computed already ([B, N, d_model]; e.g. for attributions).
  EncoderOutput EncodeWithImageTokens(const torch::Tensor& image_tokens, const torch::Tensor& text_ids,
                                      const torch::Tensor& text_mask = {});

  // Teacher forcing: decoder_ids [R, U] (starting with decoder_start), decoder_mask [R, U] (undefined
  // = all real) -> logits [R, U, vocab]. R may be a multiple k of the encoder batch B: rows
  // b*k .. b*k+k-1 then all read input b. Differentiable.
  torch::Tensor DecodeLogits(const torch::Tensor& decoder_ids, const torch::Tensor& decoder_mask,
                             const EncoderOutput& encoded);

  // Incremental decoding for Generate(): rows = B * beams (input b's beams contiguous), cross-attention
  // keys/values computed once, the self-attention cache grows one step per Step. Runs without
  // autograd. The stepper keeps the model alive.
  std::unique_ptr<DecoderStepper> MakeStepper(const EncoderOutput& encoded, int64_t beams = 1);

  // Σ_u log p(target_u | image, prompt, target_<u) per row [B] (float32), teacher-forced with
  // decoder input [decoder_start ; target[:-1]]. target_ids [B, U] are the tokens the decoder should
  // emit after decoder_start (e.g. `<s>` caption `</s>`); target_mask [B, U] drops padded positions.
  // Differentiable with respect to `pixels` (and to the weights when trainable).
  torch::Tensor TeacherForcedLogProb(const torch::Tensor& pixels, const torch::Tensor& prompt_ids,
                                     const torch::Tensor& target_ids, const torch::Tensor& prompt_mask = {},
                                     const torch::Tensor& target_mask = {});

  // Token embeddings (× embed_scale) [.., d_model] and the LM head (hidden [.., d_model] -> logits).
  torch::Tensor EmbedTokens(const torch::Tensor& ids) const;
  torch::Tensor Logits(const torch::Tensor& hidden) const;

  DaViT& vision_tower() { return vision_tower_; }

  ~Florence2ModelImpl() override;

 private:
  friend class Florence2Stepper;
  struct Weights;

  explicit Florence2ModelImpl(Florence2Config config);
  // Fetches every tensor of Florence2TensorShapes through `get`; `final_logits_bias` [1, vocab] may be
  // undefined (zero).
  void Build(const TensorGetter& get, const torch::Tensor& final_logits_bias);
  // Cross-attention keys/values ([R, heads, S, head_dim]) of every decoder layer for encoder states [R, S, D].
  std::vector<LayerKV> CrossKeysValues(const torch::Tensor& encoder_hidden) const;
  // Decoder hidden states for ids [R, U] at positions past_len..; self_allowed [R, 1, U, past_len + U];
  // `self_cache` (may be null) holds past keys/values and receives the extended ones.
  torch::Tensor DecoderHidden(const torch::Tensor& ids, int64_t past_len, const torch::Tensor& self_allowed,
                              std::vector<LayerKV>* self_cache, const std::vector<LayerKV>& cross,
                              const torch::Tensor& cross_allowed) const;

  Florence2Config config_;
  DaViT vision_tower_{nullptr};
  std::unique_ptr<Weights> w_;
  std::vector<std::pair<std::string, torch::Tensor>> named_;  // every saved tensor, native names
};

// Every tensor of the native layout save_pretrained writes for `config`, with shapes (the visual
// temporal table included; lm_head.weight only when untied).
TensorShapes Florence2TensorShapes(const Florence2Config& config);

// The original microsoft remote-code name of a native tensor name ("model.vision_tower.convs.0.conv.weight"
// -> "vision_tower.convs.0.proj.weight", "model.language_model.X" -> "language_model.model.X", ...).
// image_projection is stored transposed there ([C_last, projection_dim]).
std::string Florence2OriginalName(const std::string& native_name);

// The 1D sinusoid table of the projector's temporal embedding [rows, dim]: even columns sin, odd cos.
torch::Tensor Florence2TemporalTable(int64_t rows, int64_t dim);

}  // namespace viper::models
