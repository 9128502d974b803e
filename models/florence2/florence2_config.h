// Florence-2 configuration: the native transformers config.json (Florence2Config with nested
// `vision_config` (Florence2VisionConfig, model_type "florence_vision") and `text_config` (BartConfig,
// model_type "bart")), read with full validation and written so transformers loads it.
//
// transformers' save_pretrained writes only the fields that differ from the class defaults (also
// inside the nested configs), so an absent field takes transformers' default: Florence2VisionConfig's
// for the vision part (the base DaViT), BartConfig's for the text part (bart-large: d_model 1024,
// 12 + 12 layers, 16 heads, FFN 4096, vocab 50265, 1024 positions).
//
// The original microsoft/Florence-2-* config.json (remote code: `dim_embed`, `image_pos_embed`,
// `visual_temporal_embedding`, text model_type "florence2_language") is read too.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace viper::models {

// The DaViT tower and the multi-modal projector (transformers keeps both in vision_config).
struct Florence2VisionConfig {
  int64_t in_channels = 3;
  // One entry per stage.
  std::vector<int64_t> depths = {1, 1, 9, 1};
  std::vector<int64_t> embed_dim = {128, 256, 512, 1024};  // original: dim_embed
  std::vector<int64_t> num_heads = {4, 8, 16, 32};         // window attention heads
  std::vector<int64_t> num_groups = {4, 8, 16, 32};        // channel attention groups
  std::vector<int64_t> patch_size = {7, 3, 3, 3};          // conv kernel of each stage's embedding
  std::vector<int64_t> patch_stride = {4, 2, 2, 2};
  std::vector<int64_t> patch_padding = {3, 1, 1, 1};
  std::vector<bool> patch_prenorm = {false, true, true, true};  // LayerNorm before (true) or after the conv
  int64_t window_size = 12;
  double mlp_ratio = 4.0;
  bool qkv_bias = true;
  std::string activation_function = "gelu";  // exact (erf) GELU; the only one supported
  double drop_path_rate = 0.1;               // training only; ignored here
  // Projector.
  int64_t projection_dim = 1024;           // must equal text d_model
  int64_t max_temporal_embeddings = 100;   // sinusoidal "temporal" table rows
  int64_t max_position_embeddings = 50;    // learned 2D row/column table rows (max grid side)

  int64_t num_stages() const { return static_cast<int64_t>(embed_dim.size()); }
  int64_t out_dim() const { return embed_dim.back(); }
  int64_t mlp_hidden(int64_t stage) const {
    return static_cast<int64_t>(static_cast<double>(embed_dim[stage]) * mlp_ratio);
  }
};

// The BART encoder-decoder (post-LN, learned positions offset by 2, layernorm_embedding).
struct Florence2TextConfig {
  std::string model_type = "bart";
  int64_t vocab_size = 50265;
  int64_t d_model = 1024;
  int64_t encoder_layers = 12;
  int64_t decoder_layers = 12;
  int64_t encoder_attention_heads = 16;
  int64_t decoder_attention_heads = 16;
  int64_t encoder_ffn_dim = 4096;
  int64_t decoder_ffn_dim = 4096;
  int64_t max_position_embeddings = 1024;  // the tables hold max_position_embeddings + 2 rows
  std::string activation_function = "gelu";
  bool scale_embedding = false;  // true: token embeddings × sqrt(d_model)
  double layer_norm_eps = 1e-5;  // nn.LayerNorm's default (not a BartConfig field)
  int64_t pad_token_id = 1;
  int64_t bos_token_id = 0;
  int64_t eos_token_id = 2;
  int64_t decoder_start_token_id = 2;
  std::optional<int64_t> forced_bos_token_id;  // Florence-2: 0
  std::optional<int64_t> forced_eos_token_id;  // BartConfig: 2

  double embed_scale() const;
};

struct Florence2Config {
  Florence2VisionConfig vision;
  Florence2TextConfig text;
  int64_t image_token_id = 51289;  // the `<image>` placeholder (never embedded here)
  bool tie_word_embeddings = true;
  std::string torch_dtype;  // "float16", "float32", ... or empty
  // The image processor (preprocessor_config.json when the folder has one; else these defaults).
  int64_t image_height = 768;
  int64_t image_width = 768;
  std::array<double, 3> image_mean = {0.485, 0.456, 0.406};
  std::array<double, 3> image_std = {0.229, 0.224, 0.225};

  // Side of the last stage's map for an input side (conv arithmetic of every stage).
  int64_t FeatureSide(int64_t input_side) const;
  // Visual tokens for an image: 1 (spatial mean) + h × w of the last stage; 577 at 768×768 (base).
  int64_t NumImageTokens(int64_t height, int64_t width) const;
};

// Reads `path_or_folder`, or `path_or_folder/config.json` when it is a folder; in the folder case a
// `preprocessor_config.json` beside it supplies the image size, mean and std.
absl::StatusOr<Florence2Config> LoadFlorence2Config(const std::string& path_or_folder);

// Parses config.json text; `source` names the file in every error.
absl::StatusOr<Florence2Config> ParseFlorence2Config(absl::string_view json_text, absl::string_view source);

// Checks sizes, list lengths, divisibility (heads and groups into each stage's dim, heads into
// d_model), projection_dim == d_model, even last stage dim (sinusoid table), token ids inside the
// vocabulary. Errors name `source` and the field, e.g. "vision_config.num_heads[2]".
absl::Status ValidateFlorence2Config(const Florence2Config& config, absl::string_view source);

// The JSON text WriteFlorence2Config writes: every field, in transformers' native layout
// (architectures Florence2ForConditionalGeneration).
std::string Florence2ConfigToJson(const Florence2Config& config);
// Validates, then writes atomically (temporary file + rename).
absl::Status WriteFlorence2Config(const Florence2Config& config, const std::string& path);

// microsoft/Florence-2-base as published (DaViT (1,1,9,1) × (128,256,512,1024), window 12; BART
// 6 + 6 layers, d_model 768, 12 heads, FFN 3072; projection 768; `<image>` = 51289). vocab_size is
// 51328, the native checkpoint's (transformers' converter resizes 51289 + `<image>` to a multiple of
// 64); the original remote-code config says 51289.
Florence2Config Florence2BaseConfig();

// A small Florence-2 for tests: the base stage layout (kernels 7/3/3/3, strides 4/2/2/2, so 768
// px still gives 24×24 = 576 + 1 tokens) with vision dims {8, 16, 24, 32}, heads = groups {2, 2, 4, 4};
// BART with `d_model` (= projection_dim), `layers` encoder and decoder layers, `heads` heads, FFN
// `ffn_dim`, 1024 positions; ids bos 0, pad 1, eos 2, decoder_start 2, forced bos 0;
// image_token_id = vocab_size - 1.
Florence2Config TinyFlorence2Config(int64_t vocab_size = 96, int64_t d_model = 32, int64_t layers = 2,
                                    int64_t heads = 4, int64_t ffn_dim = 64, int64_t window_size = 4);

}  // namespace viper::models
