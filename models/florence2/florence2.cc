#include "models/florence2/florence2.h"

#include <cmath>
#include <filesystem>
#include <map>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/status_macros.h"
#include "models/core/attention.h"
#include "models/core/layer_norm.h"
#include "models/formats/safetensors.h"

namespace viper::models {
namespace {

const char kVisionPrefix[] = "model.vision_tower.";
const char kProjectorPrefix[] = "model.multi_modal_projector.";
const char kTextPrefix[] = "model.language_model.";
const char kSharedName[] = "model.language_model.shared.weight";
const char kTemporalName[] = "model.multi_modal_projector.visual_temporal_embed.pos_idx_to_embed";
const char kProjectionName[] = "model.multi_modal_projector.image_projection.weight";
const char kFinalLogitsBias[] = "final_logits_bias";

struct Affine {
  torch::Tensor weight, bias;
};

torch::Tensor Linear(const torch::Tensor& x, const Affine& a) { return torch::linear(x, a.weight, a.bias); }

std::string DtypeName(torch::ScalarType t) {
  switch (t) {
    case torch::kFloat32: return "float32";
    case torch::kFloat16: return "float16";
    case torch::kBFloat16: return "bfloat16";
    case torch::kFloat64: return "float64";
    default: return "float32";
  }
}

// [R, S, D] -> [R, heads, S, D / heads]
torch::Tensor SplitHeads(const torch::Tensor& x, int64_t heads) {
  return x.view({x.size(0), x.size(1), heads, x.size(2) / heads}).transpose(1, 2);
}
// [R, heads, S, hd] -> [R, S, heads * hd]
torch::Tensor MergeHeads(const torch::Tensor& x) {
  return x.transpose(1, 2).reshape({x.size(0), x.size(2), x.size(1) * x.size(3)});
}

bool IsNormWeight(const std::string& name) {
  return absl::EndsWith(name, "norm.weight") || absl::StrContains(name, "layernorm_embedding.weight");
}

}  // namespace

struct Florence2ModelImpl::Weights {
  struct Attention {
    Affine q, k, v, out;
  };
  struct EncoderLayer {
    Attention self_attn;
    Affine self_attn_layer_norm, fc1, fc2, final_layer_norm;
  };
  struct DecoderLayer {
    Attention self_attn;
    Affine self_attn_layer_norm;
    Attention encoder_attn;
    Affine encoder_attn_layer_norm, fc1, fc2, final_layer_norm;
  };
  // Projector.
  torch::Tensor image_projection;  // [P, C]
  Affine image_proj_norm;
  torch::Tensor row_embeddings, column_embeddings, temporal;
  // BART.
  torch::Tensor shared;
  torch::Tensor encoder_positions, decoder_positions;
  Affine encoder_layernorm_embedding, decoder_layernorm_embedding;
  std::vector<EncoderLayer> encoder;
  std::vector<DecoderLayer> decoder;
  torch::Tensor lm_head;            // undefined when tied
  torch::Tensor final_logits_bias;  // [1, V]; undefined when absent (zero)
};

// ----------------------------------------------------------------------------------------------
// Names.

TensorShapes Florence2TensorShapes(const Florence2Config& c) {
  TensorShapes out = DaViTTensorShapes(c.vision, kVisionPrefix);
  const int64_t C = c.vision.out_dim(), P = c.vision.projection_dim;
  const std::string mp = kProjectorPrefix;
  out.push_back({mp + "image_projection.weight", {P, C}});
  out.push_back({mp + "image_proj_norm.weight", {P}});
  out.push_back({mp + "image_proj_norm.bias", {P}});
  out.push_back({mp + "image_position_embed.row_embeddings.weight", {c.vision.max_position_embeddings, C / 2}});
  out.push_back({mp + "image_position_embed.column_embeddings.weight", {c.vision.max_position_embeddings, C - C / 2}});
  out.push_back({kTemporalName, {c.vision.max_temporal_embeddings, C}});
  const Florence2TextConfig& t = c.text;
  const int64_t D = t.d_model;
  out.push_back({kSharedName, {t.vocab_size, D}});
  for (const bool encoder : {true, false}) {
    const std::string side = absl::StrCat(kTextPrefix, encoder ? "encoder." : "decoder.");
    const int64_t layers = encoder ? t.encoder_layers : t.decoder_layers;
    const int64_t ffn = encoder ? t.encoder_ffn_dim : t.decoder_ffn_dim;
    out.push_back({side + "embed_positions.weight", {t.max_position_embeddings + 2, D}});
    for (int64_t i = 0; i < layers; ++i) {
      const std::string p = absl::StrCat(side, "layers.", i, ".");
      auto attention = [&](const std::string& a) {
        for (const char* proj : {"q_proj", "k_proj", "v_proj", "out_proj"}) {
          out.push_back({absl::StrCat(p, a, ".", proj, ".weight"), {D, D}});
          out.push_back({absl::StrCat(p, a, ".", proj, ".bias"), {D}});
        }
        out.push_back({absl::StrCat(p, a, "_layer_norm.weight"), {D}});
        out.push_back({absl::StrCat(p, a, "_layer_norm.bias"), {D}});
      };
      attention("self_attn");
      if (!encoder) attention("encoder_attn");
      out.push_back({p + "fc1.weight", {ffn, D}});
      out.push_back({p + "fc1.bias", {ffn}});
      out.push_back({p + "fc2.weight", {D, ffn}});
      out.push_back({p + "fc2.bias", {D}});
      out.push_back({p + "final_layer_norm.weight", {D}});
      out.push_back({p + "final_layer_norm.bias", {D}});
    }
    out.push_back({side + "layernorm_embedding.weight", {D}});
    out.push_back({side + "layernorm_embedding.bias", {D}});
  }
  if (!c.tie_word_embeddings) out.push_back({"lm_head.weight", {t.vocab_size, D}});
  return out;
}

std::string Florence2OriginalName(const std::string& name) {
  auto replace_once = [](std::string s, const std::string& from, const std::string& to) {
    const size_t at = s.find(from);
    if (at != std::string::npos) s.replace(at, from.size(), to);
    return s;
  };
  const std::string vision = kVisionPrefix;
  if (absl::StartsWith(name, vision)) {
    const std::string rest = name.substr(vision.size());
    if (absl::StartsWith(rest, "convs.")) return "vision_tower." + replace_once(rest, ".conv.", ".proj.");
    for (const std::string sub : {"spatial_block.", "channel_block."}) {
      const size_t at = rest.find(sub);
      if (at == std::string::npos) continue;
      const std::string head = rest.substr(0, at + sub.size());
      const std::string tail = rest.substr(at + sub.size());
      const std::string attn = sub == "spatial_block." ? "window_attn" : "channel_attn";
      std::string mapped = tail;
      if (absl::StartsWith(tail, "conv1.")) mapped = "conv1.fn.dw." + tail.substr(6);
      else if (absl::StartsWith(tail, "conv2.")) mapped = "conv2.fn.dw." + tail.substr(6);
      else if (absl::StartsWith(tail, "norm1.")) mapped = attn + ".norm." + tail.substr(6);
      else if (absl::StartsWith(tail, "norm2.")) mapped = "ffn.norm." + tail.substr(6);
      else if (absl::StartsWith(tail, attn + ".")) mapped = attn + ".fn." + tail.substr(attn.size() + 1);
      else if (absl::StartsWith(tail, "ffn.")) mapped = "ffn.fn.net." + tail.substr(4);
      return "vision_tower." + head + mapped;
    }
    return "vision_tower." + rest;
  }
  const std::string projector = kProjectorPrefix;
  if (absl::StartsWith(name, projector)) {
    const std::string rest = name.substr(projector.size());
    if (rest == "image_projection.weight") return "image_projection";
    if (absl::StartsWith(rest, "image_position_embed.")) return "image_pos_embed." + rest.substr(21);
    return rest;
  }
  const std::string text = kTextPrefix;
  if (absl::StartsWith(name, text)) return "language_model.model." + name.substr(text.size());
  if (name == "lm_head.weight") return "language_model.lm_head.weight";
  if (name == kFinalLogitsBias) return "language_model.final_logits_bias";
  return name;
}

torch::Tensor Florence2TemporalTable(int64_t rows, int64_t dim) {
  const int64_t half = dim / 2;
  const double step = std::log(10000.0) / static_cast<double>(half);
  auto freq = torch::exp(torch::arange(half, torch::kInt64).to(torch::kFloat32) * -step);
  auto args = torch::arange(rows, torch::kFloat32).unsqueeze(1) * freq.unsqueeze(0);
  auto table = torch::zeros({rows, dim}, torch::kFloat32);
  table.slice(1, 0, dim, 2).copy_(torch::sin(args));
  table.slice(1, 1, dim, 2).copy_(torch::cos(args));
  return table;
}

// ----------------------------------------------------------------------------------------------
// Construction, loading, saving.

Florence2ModelImpl::Florence2ModelImpl(Florence2Config config) : config_(std::move(config)) {}
Florence2ModelImpl::~Florence2ModelImpl() = default;

void Florence2ModelImpl::Build(const TensorGetter& get, const torch::Tensor& final_logits_bias) {
  w_ = std::make_unique<Weights>();
  vision_tower_ = register_module("vision_tower", DaViT(config_.vision, kVisionPrefix, get));
  std::map<std::string, std::vector<int64_t>> shapes;
  for (const auto& [name, shape] : Florence2TensorShapes(config_)) shapes[name] = shape;
  auto fetch = [&](const std::string& name) {
    auto it = shapes.find(name);
    TORCH_CHECK(it != shapes.end(), "Florence2: no tensor named ", name);
    torch::Tensor t = RegisterNamedTensor(*this, name, get(name, it->second));
    named_.push_back({name, t});
    return t;
  };
  auto affine = [&](const std::string& prefix) { return Affine{fetch(prefix + ".weight"), fetch(prefix + ".bias")}; };
  const std::string mp = kProjectorPrefix;
  w_->image_projection = fetch(mp + "image_projection.weight");
  w_->image_proj_norm = affine(mp + "image_proj_norm");
  w_->row_embeddings = fetch(mp + "image_position_embed.row_embeddings.weight");
  w_->column_embeddings = fetch(mp + "image_position_embed.column_embeddings.weight");
  w_->temporal = fetch(kTemporalName);
  w_->shared = fetch(kSharedName);
  const Florence2TextConfig& t = config_.text;
  for (const bool encoder : {true, false}) {
    const std::string side = absl::StrCat(kTextPrefix, encoder ? "encoder." : "decoder.");
    (encoder ? w_->encoder_positions : w_->decoder_positions) = fetch(side + "embed_positions.weight");
    const int64_t layers = encoder ? t.encoder_layers : t.decoder_layers;
    for (int64_t i = 0; i < layers; ++i) {
      const std::string p = absl::StrCat(side, "layers.", i, ".");
      auto attention = [&](const std::string& a) {
        return Weights::Attention{affine(p + a + ".q_proj"), affine(p + a + ".k_proj"), affine(p + a + ".v_proj"),
                                  affine(p + a + ".out_proj")};
      };
      if (encoder) {
        Weights::EncoderLayer l;
        l.self_attn = attention("self_attn");
        l.self_attn_layer_norm = affine(p + "self_attn_layer_norm");
        l.fc1 = affine(p + "fc1");
        l.fc2 = affine(p + "fc2");
        l.final_layer_norm = affine(p + "final_layer_norm");
        w_->encoder.push_back(std::move(l));
      } else {
        Weights::DecoderLayer l;
        l.self_attn = attention("self_attn");
        l.self_attn_layer_norm = affine(p + "self_attn_layer_norm");
        l.encoder_attn = attention("encoder_attn");
        l.encoder_attn_layer_norm = affine(p + "encoder_attn_layer_norm");
        l.fc1 = affine(p + "fc1");
        l.fc2 = affine(p + "fc2");
        l.final_layer_norm = affine(p + "final_layer_norm");
        w_->decoder.push_back(std::move(l));
      }
    }
    (encoder ? w_->encoder_layernorm_embedding : w_->decoder_layernorm_embedding) = affine(side + "layernorm_embedding");
  }
  if (!config_.tie_word_embeddings) w_->lm_head = fetch("lm_head.weight");
  if (final_logits_bias.defined()) {
    w_->final_logits_bias = register_buffer("final_logits_bias", final_logits_bias);
  }
}

absl::StatusOr<std::shared_ptr<Florence2ModelImpl>> Florence2ModelImpl::FromFolder(const std::string& dir,
                                                                                  torch::Device device,
                                                                                  torch::ScalarType dtype) {
  VIPER_ASSIGN_OR_RETURN(Florence2Config config, LoadFlorence2Config(dir));
  VIPER_ASSIGN_OR_RETURN(CheckpointTensors ckpt, CheckpointTensors::OpenFolder(dir));
  // The original remote-code names, when the native ones are absent.
  const bool original = !ckpt.Has("model.vision_tower.convs.0.conv.weight") && ckpt.Has("vision_tower.convs.0.proj.weight");
  auto stored_name = [&](const std::string& native) { return original ? Florence2OriginalName(native) : native; };

  // Read and check everything first, so a bad checkpoint is one clear error.
  std::map<std::string, torch::Tensor> loaded;
  for (const auto& [name, shape] : Florence2TensorShapes(config)) {
    std::string source = stored_name(name);
    if (name == kSharedName && !ckpt.Has(source)) {
      // Tied copies transformers may have kept instead.
      for (const std::string alt : {"model.language_model.encoder.embed_tokens.weight",
                                    "model.language_model.decoder.embed_tokens.weight", "lm_head.weight"}) {
        if (ckpt.Has(stored_name(alt))) {
          source = stored_name(alt);
          break;
        }
      }
    }
    if (name == kTemporalName && !ckpt.Has(source)) {
      loaded[name] = Florence2TemporalTable(shape[0], shape[1]).to(dtype);  // a fixed buffer: recompute
      continue;
    }
    const bool transposed = original && name == kProjectionName;
    const std::vector<int64_t> expected = transposed ? std::vector<int64_t>{shape[1], shape[0]} : shape;
    VIPER_ASSIGN_OR_RETURN(torch::Tensor t, ckpt.GetChecked(source, expected, dtype));
    loaded[name] = transposed ? t.t() : t;
  }
  torch::Tensor bias;
  if (const std::string bias_name = stored_name(kFinalLogitsBias); ckpt.Has(bias_name)) {
    VIPER_ASSIGN_OR_RETURN(bias, ckpt.GetChecked(bias_name, {1, config.text.vocab_size}, dtype));
    bias = bias.to(device).clone();
  }
  std::shared_ptr<Florence2ModelImpl> model(new Florence2ModelImpl(config));
  model->Build(
      [&](const std::string& name, const std::vector<int64_t>&) {
        auto it = loaded.find(name);
        TORCH_CHECK(it != loaded.end(), "Florence2: tensor ", name, " was not loaded");
        torch::Tensor t = it->second.to(device).contiguous().clone();
        it->second = torch::Tensor();  // drop the mapping view early
        return t;
      },
      bias);
  return model;
}

std::shared_ptr<Florence2ModelImpl> Florence2ModelImpl::Random(const Florence2Config& config, uint64_t seed) {
  const absl::Status valid = ValidateFlorence2Config(config, "Florence2ModelImpl::Random");
  TORCH_CHECK(valid.ok(), valid.ToString());
  std::shared_ptr<Florence2ModelImpl> model(new Florence2ModelImpl(config));
  auto gen = at::detail::createCPUGenerator(seed);
  model->Build(
      [&](const std::string& name, const std::vector<int64_t>& shape) {
        if (name == kTemporalName) return Florence2TemporalTable(shape[0], shape[1]);
        torch::Tensor t = at::normal(0.0, 0.02, shape, gen);
        if (IsNormWeight(name)) t += 1.0;
        return t;
      },
      torch::Tensor());
  return model;
}

absl::Status Florence2ModelImpl::SaveFolder(const std::string& dir) const {
  if (w_->final_logits_bias.defined() && w_->final_logits_bias.abs().max().item<double>() != 0.0) {
    return absl::FailedPreconditionError(
        "the model has a non-zero final_logits_bias, which transformers' native Florence-2 layout cannot hold");
  }
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create ", dir, ": ", ec.message()));
  Florence2Config config = config_;
  config.torch_dtype = DtypeName(dtype());
  VIPER_RETURN_IF_ERROR(WriteFlorence2Config(config, dir + "/config.json"));
  std::vector<std::pair<std::string, torch::Tensor>> tensors = NamedTensors();
  for (auto& [name, t] : tensors) t = t.detach().to(torch::kCPU).contiguous();
  return WriteSafetensors(dir + "/model.safetensors", tensors, {{"format", "pt"}});
}

std::vector<std::pair<std::string, torch::Tensor>> Florence2ModelImpl::NamedTensors() const {
  std::vector<std::pair<std::string, torch::Tensor>> out = vision_tower_->named_tensors();
  out.insert(out.end(), named_.begin(), named_.end());
  return out;
}

torch::Device Florence2ModelImpl::device() const { return w_->shared.device(); }
torch::ScalarType Florence2ModelImpl::dtype() const { return w_->shared.scalar_type(); }

void Florence2ModelImpl::SetTrainable(bool trainable) {
  for (auto& p : parameters(/*recurse=*/true)) p.set_requires_grad(trainable);
}

// ----------------------------------------------------------------------------------------------
// Forward passes.

torch::Tensor Florence2ModelImpl::ProjectImageFeatures(const DaViTFeatures& f) {
  const int64_t h = f.height, w = f.width, C = config_.vision.out_dim();
  const int64_t max_pos = config_.vision.max_position_embeddings;
  TORCH_CHECK(h <= max_pos && w <= max_pos, "Florence2: a ", h, "x", w, " feature map exceeds the ", max_pos,
              "-entry 2D position table (image too large)");
  TORCH_CHECK(f.tokens.dim() == 3 && f.tokens.size(1) == h * w && f.tokens.size(2) == C,
              "Florence2: expected features [B, ", h * w, ", ", C, "], got ", f.tokens.sizes());
  // Position p = (row i, column j): [column_embeddings[j] ; row_embeddings[i]].
  auto col = w_->column_embeddings.narrow(0, 0, w).unsqueeze(0).expand({h, w, C - C / 2});
  auto row = w_->row_embeddings.narrow(0, 0, h).unsqueeze(1).expand({h, w, C / 2});
  auto pos = torch::cat({col, row}, -1).reshape({h * w, C});
  auto x = f.tokens + pos;
  x = x + w_->temporal[0];  // one frame: temporal position 0
  x = torch::cat({x.mean(1, /*keepdim=*/true), x}, 1);  // [spatial mean ; every position]
  x = torch::linear(x, w_->image_projection);
  return LayerNormLastDim(x, w_->image_proj_norm.weight, w_->image_proj_norm.bias, 1e-5);
}

torch::Tensor Florence2ModelImpl::EncodeImage(const torch::Tensor& pixels, std::vector<DaViTFeatures>* stages) {
  return ProjectImageFeatures(vision_tower_->forward(pixels.to(device(), dtype()), stages));
}

torch::Tensor Florence2ModelImpl::EmbedTokens(const torch::Tensor& ids) const {
  auto e = torch::embedding(w_->shared, ids.to(device(), torch::kInt64));
  const double scale = config_.text.embed_scale();
  return scale == 1.0 ? e : e * scale;
}

torch::Tensor Florence2ModelImpl::Logits(const torch::Tensor& hidden) const {
  auto logits = torch::matmul(hidden, (w_->lm_head.defined() ? w_->lm_head : w_->shared).t());
  if (w_->final_logits_bias.defined()) logits = logits + w_->final_logits_bias;
  return logits;
}

Florence2ModelImpl::EncoderOutput Florence2ModelImpl::Encode(const torch::Tensor& pixels, const torch::Tensor& text_ids,
                                                             const torch::Tensor& text_mask) {
  return EncodeWithImageTokens(EncodeImage(pixels), text_ids, text_mask);
}

Florence2ModelImpl::EncoderOutput Florence2ModelImpl::EncodeWithImageTokens(const torch::Tensor& image_tokens,
                                                                            const torch::Tensor& text_ids,
                                                                            const torch::Tensor& text_mask) {
  const Florence2TextConfig& t = config_.text;
  TORCH_CHECK(image_tokens.dim() == 3 && image_tokens.size(2) == t.d_model, "Florence2: expected image tokens [B, N, ",
              t.d_model, "], got ", image_tokens.sizes());
  const int64_t B = image_tokens.size(0), N = image_tokens.size(1);
  TORCH_CHECK(text_ids.dim() == 2 && text_ids.size(0) == B, "Florence2: expected text ids [", B, ", T], got ",
              text_ids.sizes());
  const int64_t T = text_ids.size(1), S = N + T;
  TORCH_CHECK(S <= t.max_position_embeddings, "Florence2: encoder input of ", S, " tokens exceeds max_position_embeddings ",
              t.max_position_embeddings);
  const auto bool_opts = torch::TensorOptions().dtype(torch::kBool).device(device());
  torch::Tensor text_valid = torch::ones({B, T}, bool_opts);
  if (text_mask.defined()) {
    TORCH_CHECK(text_mask.sizes() == text_ids.sizes(), "Florence2: text mask ", text_mask.sizes(), " does not match ids ",
                text_ids.sizes());
    text_valid = text_mask.to(device()).to(torch::kBool);
  }
  torch::Tensor mask = torch::cat({torch::ones({B, N}, bool_opts), text_valid}, 1);
  torch::Tensor x = torch::cat({image_tokens.to(device(), dtype()), EmbedTokens(text_ids)}, 1);
  x = x + w_->encoder_positions.narrow(0, 2, S);
  const double eps = t.layer_norm_eps;
  auto ln = [&](const torch::Tensor& v, const Affine& a) { return LayerNormLastDim(v, a.weight, a.bias, eps); };
  x = ln(x, w_->encoder_layernorm_embedding);
  const torch::Tensor allowed = mask.view({B, 1, 1, S});
  const int64_t heads = t.encoder_attention_heads;
  for (const Weights::EncoderLayer& l : w_->encoder) {
    auto q = SplitHeads(Linear(x, l.self_attn.q), heads);
    auto k = SplitHeads(Linear(x, l.self_attn.k), heads);
    auto v = SplitHeads(Linear(x, l.self_attn.v), heads);
    auto a = Linear(MergeHeads(MaskedAttention(q, k, v, allowed)), l.self_attn.out);
    x = ln(x + a, l.self_attn_layer_norm);
    auto f = Linear(torch::gelu(Linear(x, l.fc1)), l.fc2);
    x = ln(x + f, l.final_layer_norm);
  }
  return {x, mask};
}

std::vector<LayerKV> Florence2ModelImpl::CrossKeysValues(const torch::Tensor& encoder_hidden) const {
  std::vector<LayerKV> out;
  const int64_t heads = config_.text.decoder_attention_heads;
  for (const Weights::DecoderLayer& l : w_->decoder) {
    out.push_back({SplitHeads(Linear(encoder_hidden, l.encoder_attn.k), heads),
                   SplitHeads(Linear(encoder_hidden, l.encoder_attn.v), heads)});
  }
  return out;
}

torch::Tensor Florence2ModelImpl::DecoderHidden(const torch::Tensor& ids, int64_t past_len, const torch::Tensor& self_allowed,
                                                std::vector<LayerKV>* self_cache, const std::vector<LayerKV>& cross,
                                                const torch::Tensor& cross_allowed) const {
  const Florence2TextConfig& t = config_.text;
  const int64_t U = ids.size(1);
  TORCH_CHECK(past_len + U <= t.max_position_embeddings, "Florence2: decoder position ", past_len + U,
              " exceeds max_position_embeddings ", t.max_position_embeddings);
  const double eps = t.layer_norm_eps;
  auto ln = [&](const torch::Tensor& v, const Affine& a) { return LayerNormLastDim(v, a.weight, a.bias, eps); };
  torch::Tensor x = EmbedTokens(ids) + w_->decoder_positions.narrow(0, 2 + past_len, U);
  x = ln(x, w_->decoder_layernorm_embedding);
  const int64_t heads = t.decoder_attention_heads;
  if (self_cache != nullptr && self_cache->size() != w_->decoder.size()) self_cache->resize(w_->decoder.size());
  for (size_t li = 0; li < w_->decoder.size(); ++li) {
    const Weights::DecoderLayer& l = w_->decoder[li];
    auto q = SplitHeads(Linear(x, l.self_attn.q), heads);
    auto k = SplitHeads(Linear(x, l.self_attn.k), heads);
    auto v = SplitHeads(Linear(x, l.self_attn.v), heads);
    if (self_cache != nullptr) {
      LayerKV& c = (*self_cache)[li];
      if (c.k.defined()) {
        k = torch::cat({c.k, k}, 2);
        v = torch::cat({c.v, v}, 2);
      }
      c = {k, v};
    }
    auto a = Linear(MergeHeads(MaskedAttention(q, k, v, self_allowed)), l.self_attn.out);
    x = ln(x + a, l.self_attn_layer_norm);
    auto cq = SplitHeads(Linear(x, l.encoder_attn.q), heads);
    auto c = Linear(MergeHeads(MaskedAttention(cq, cross[li].k, cross[li].v, cross_allowed)), l.encoder_attn.out);
    x = ln(x + c, l.encoder_attn_layer_norm);
    auto f = Linear(torch::gelu(Linear(x, l.fc1)), l.fc2);
    x = ln(x + f, l.final_layer_norm);
  }
  return x;
}

torch::Tensor Florence2ModelImpl::DecodeLogits(const torch::Tensor& decoder_ids, const torch::Tensor& decoder_mask,
                                               const EncoderOutput& encoded) {
  TORCH_CHECK(decoder_ids.dim() == 2, "Florence2: expected decoder ids [R, U], got ", decoder_ids.sizes());
  const int64_t R = decoder_ids.size(0), U = decoder_ids.size(1);
  const int64_t B = encoded.hidden.size(0), S = encoded.hidden.size(1);
  TORCH_CHECK(B > 0 && R % B == 0, "Florence2: ", R, " decoder rows for ", B, " encoder rows");
  torch::Tensor hidden = encoded.hidden, mask = encoded.mask.to(torch::kBool);
  if (R != B) {
    hidden = hidden.repeat_interleave(R / B, 0);
    mask = mask.repeat_interleave(R / B, 0);
  }
  const auto bool_opts = torch::TensorOptions().dtype(torch::kBool).device(device());
  torch::Tensor allowed = torch::ones({U, U}, bool_opts).tril().view({1, 1, U, U});
  if (decoder_mask.defined()) {
    TORCH_CHECK(decoder_mask.sizes() == decoder_ids.sizes(), "Florence2: decoder mask ", decoder_mask.sizes(),
                " does not match ids ", decoder_ids.sizes());
    allowed = allowed.logical_and(decoder_mask.to(device()).to(torch::kBool).view({R, 1, 1, U}));
  } else {
    allowed = allowed.expand({R, 1, U, U});
  }
  auto x = DecoderHidden(decoder_ids, 0, allowed, nullptr, CrossKeysValues(hidden.to(dtype())),
                         mask.to(device()).view({R, 1, 1, S}));
  return Logits(x);
}

torch::Tensor Florence2ModelImpl::TeacherForcedLogProb(const torch::Tensor& pixels, const torch::Tensor& prompt_ids,
                                                       const torch::Tensor& target_ids, const torch::Tensor& prompt_mask,
                                                       const torch::Tensor& target_mask) {
  TORCH_CHECK(target_ids.dim() == 2 && target_ids.size(1) >= 1, "Florence2: expected target ids [B, U>=1], got ",
              target_ids.sizes());
  const int64_t B = target_ids.size(0), U = target_ids.size(1);
  EncoderOutput enc = Encode(pixels, prompt_ids, prompt_mask);
  TORCH_CHECK(enc.hidden.size(0) == B, "Florence2: ", B, " targets for ", enc.hidden.size(0), " images");
  auto targets = target_ids.to(device(), torch::kInt64);
  auto start = torch::full({B, 1}, config_.text.decoder_start_token_id, targets.options());
  auto decoder_ids = torch::cat({start, targets.narrow(1, 0, U - 1)}, 1);
  torch::Tensor decoder_mask, valid;
  if (target_mask.defined()) {
    valid = target_mask.to(device()).to(torch::kBool);
    decoder_mask = torch::cat({torch::ones({B, 1}, valid.options()), valid.narrow(1, 0, U - 1)}, 1);
  }
  auto logp = torch::log_softmax(DecodeLogits(decoder_ids, decoder_mask, enc).to(torch::kFloat32), -1);
  auto picked = logp.gather(-1, targets.unsqueeze(-1)).squeeze(-1);  // [B, U]
  if (valid.defined()) picked = picked * valid.to(torch::kFloat32);
  return picked.sum(1);
}

// ----------------------------------------------------------------------------------------------
// Incremental decoding.

class Florence2Stepper : public DecoderStepper {
 public:
  Florence2Stepper(std::shared_ptr<Florence2ModelImpl> model, const Florence2ModelImpl::EncoderOutput& enc,
                   int64_t beams)
      : model_(std::move(model)) {
    torch::NoGradGuard no_grad;
    TORCH_CHECK(beams >= 1, "Florence2: beams must be >= 1, got ", beams);
    const int64_t B = enc.hidden.size(0), S = enc.hidden.size(1);
    rows_ = B * beams;
    // Keys/values of the encoder states once per input, then shared by its beams.
    cross_ = model_->CrossKeysValues(enc.hidden.to(model_->device(), model_->dtype()));
    torch::Tensor mask = enc.mask.to(model_->device()).to(torch::kBool);
    if (beams > 1) {
      for (LayerKV& kv : cross_) {
        kv.k = kv.k.repeat_interleave(beams, 0);
        kv.v = kv.v.repeat_interleave(beams, 0);
      }
      mask = mask.repeat_interleave(beams, 0);
    }
    cross_allowed_ = mask.view({rows_, 1, 1, S});
    self_.resize(model_->config().text.decoder_layers);
    for (int64_t r = 0; r < rows_; ++r) input_of_row_.push_back(r / beams);
  }

  int64_t rows() const override { return rows_; }

  torch::Tensor Step(const torch::Tensor& last_tokens) override {
    torch::NoGradGuard no_grad;
    TORCH_CHECK(last_tokens.numel() == rows_, "Florence2 stepper: ", last_tokens.numel(), " tokens for ", rows_, " rows");
    auto ids = last_tokens.reshape({rows_, 1}).to(model_->device(), torch::kInt64);
    auto allowed = torch::ones({rows_, 1, 1, step_ + 1}, torch::TensorOptions().dtype(torch::kBool).device(model_->device()));
    auto h = model_->DecoderHidden(ids, step_, allowed, &self_, cross_, cross_allowed_);
    ++step_;
    return model_->Logits(h).select(1, 0).to(torch::kFloat32);
  }

  void Reorder(const torch::Tensor& row_indices) override {
    torch::NoGradGuard no_grad;
    auto idx = row_indices.to(torch::kCPU, torch::kInt64).contiguous().view({-1});
    const int64_t n = idx.numel();
    std::vector<int64_t> inputs(n);
    const int64_t* p = idx.data_ptr<int64_t>();
    for (int64_t i = 0; i < n; ++i) {
      TORCH_CHECK(p[i] >= 0 && p[i] < rows_, "Florence2 stepper: row index ", p[i], " outside [0, ", rows_, ")");
      inputs[i] = input_of_row_[p[i]];
    }
    auto dev_idx = idx.to(model_->device());
    for (LayerKV& kv : self_) {
      if (!kv.k.defined()) continue;
      kv.k = kv.k.index_select(0, dev_idx);
      kv.v = kv.v.index_select(0, dev_idx);
    }
    // Cross keys/values depend only on the input a row reads; skip the copy when that is unchanged.
    if (inputs != input_of_row_) {
      for (LayerKV& kv : cross_) {
        kv.k = kv.k.index_select(0, dev_idx);
        kv.v = kv.v.index_select(0, dev_idx);
      }
      cross_allowed_ = cross_allowed_.index_select(0, dev_idx);
    }
    input_of_row_ = std::move(inputs);
    rows_ = n;
  }

 private:
  std::shared_ptr<Florence2ModelImpl> model_;
  int64_t rows_ = 0;
  int64_t step_ = 0;
  std::vector<LayerKV> self_, cross_;
  torch::Tensor cross_allowed_;
  std::vector<int64_t> input_of_row_;
};

std::unique_ptr<DecoderStepper> Florence2ModelImpl::MakeStepper(const EncoderOutput& encoded, int64_t beams) {
  auto self = std::static_pointer_cast<Florence2ModelImpl>(shared_from_this());
  return std::make_unique<Florence2Stepper>(std::move(self), encoded, beams);
}

}  // namespace viper::models
