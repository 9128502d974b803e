#include "models/florence2/florence2_config.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <filesystem>
#include <limits>
#include <nlohmann/json.hpp>

#include "common/file_io.h"
#include "absl/strings/str_cat.h"
#include "common/status_macros.h"

namespace viper::models {
namespace {

using Json = nlohmann::json;

// The first transformers release with the native Florence-2 classes.
constexpr char kTransformersVersion[] = "4.56.0";

// Typed field access; every error names the field (with its nested prefix) and the file.
class Fields {
 public:
  Fields(const Json& object, std::string prefix, absl::string_view source)
      : object_(object), prefix_(std::move(prefix)), source_(source) {}

  // Absent and null are the same: transformers writes null for unset optional fields.
  const Json* Find(absl::string_view field) const {
    if (!object_.is_object()) return nullptr;
    auto it = object_.find(std::string(field));
    if (it == object_.end() || it->is_null()) return nullptr;
    return &*it;
  }
  bool Present(absl::string_view field) const { return Find(field) != nullptr; }
  std::string Name(absl::string_view field) const { return absl::StrCat(prefix_, field); }

  absl::Status WrongType(absl::string_view field, absl::string_view want, const Json& got) const {
    return absl::InvalidArgumentError(
        absl::StrCat("field '", Name(field), "' in ", source_, " must be ", want, ", got ", got.dump()));
  }

  absl::StatusOr<int64_t> IntValue(absl::string_view field, const Json& v) const {
    if (!v.is_number_integer() ||
        (v.is_number_unsigned() && v.get<uint64_t>() > static_cast<uint64_t>(std::numeric_limits<int64_t>::max()))) {
      return WrongType(field, "an integer", v);
    }
    return v.get<int64_t>();
  }
  absl::StatusOr<int64_t> IntOr(absl::string_view field, int64_t fallback) const {
    const Json* v = Find(field);
    if (v == nullptr) return fallback;
    return IntValue(field, *v);
  }
  absl::StatusOr<std::optional<int64_t>> OptionalInt(absl::string_view field) const {
    const Json* v = Find(field);
    if (v == nullptr) return std::optional<int64_t>();
    VIPER_ASSIGN_OR_RETURN(int64_t x, IntValue(field, *v));
    return std::optional<int64_t>(x);
  }
  absl::StatusOr<double> DoubleOr(absl::string_view field, double fallback) const {
    const Json* v = Find(field);
    if (v == nullptr) return fallback;
    if (!v->is_number()) return WrongType(field, "a number", *v);
    return v->get<double>();
  }
  absl::StatusOr<bool> BoolOr(absl::string_view field, bool fallback) const {
    const Json* v = Find(field);
    if (v == nullptr) return fallback;
    if (!v->is_boolean()) return WrongType(field, "true or false", *v);
    return v->get<bool>();
  }
  absl::StatusOr<std::string> StringOr(absl::string_view field, std::string fallback) const {
    const Json* v = Find(field);
    if (v == nullptr) return fallback;
    if (!v->is_string()) return WrongType(field, "a string", *v);
    return v->get<std::string>();
  }
  absl::StatusOr<std::vector<int64_t>> IntListOr(absl::string_view field, std::vector<int64_t> fallback) const {
    const Json* v = Find(field);
    if (v == nullptr) return fallback;
    if (!v->is_array()) return WrongType(field, "a list of integers", *v);
    std::vector<int64_t> out;
    for (size_t i = 0; i < v->size(); ++i) {
      VIPER_ASSIGN_OR_RETURN(int64_t x, IntValue(absl::StrCat(field, "[", i, "]"), (*v)[i]));
      out.push_back(x);
    }
    return out;
  }
  absl::StatusOr<std::vector<bool>> BoolListOr(absl::string_view field, std::vector<bool> fallback) const {
    const Json* v = Find(field);
    if (v == nullptr) return fallback;
    if (!v->is_array()) return WrongType(field, "a list of true/false", *v);
    std::vector<bool> out;
    for (size_t i = 0; i < v->size(); ++i) {
      if (!(*v)[i].is_boolean()) return WrongType(absl::StrCat(field, "[", i, "]"), "true or false", (*v)[i]);
      out.push_back((*v)[i].get<bool>());
    }
    return out;
  }
  // A nested object, or null when absent; an error when present but not an object.
  absl::StatusOr<const Json*> ObjectOrNull(absl::string_view field) const {
    const Json* v = Find(field);
    if (v == nullptr) return static_cast<const Json*>(nullptr);
    if (!v->is_object()) return WrongType(field, "an object", *v);
    return v;
  }

 private:
  const Json& object_;
  std::string prefix_;
  absl::string_view source_;
};

absl::Status Invalid(absl::string_view source, absl::string_view field, absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat("field '", field, "' in ", source, " ", what));
}

absl::Status Positive(absl::string_view source, absl::string_view field, int64_t v) {
  if (v > 0) return absl::OkStatus();
  return Invalid(source, field, absl::StrCat("must be positive, got ", v));
}

absl::Status NonNegative(absl::string_view source, absl::string_view field, int64_t v) {
  if (v >= 0) return absl::OkStatus();
  return Invalid(source, field, absl::StrCat("must be >= 0, got ", v));
}

absl::Status InVocab(absl::string_view source, absl::string_view field, int64_t id, int64_t vocab) {
  if (id >= 0 && id < vocab) return absl::OkStatus();
  return Invalid(source, field, absl::StrCat("= ", id, " is outside the vocabulary [0, ", vocab, ")"));
}


absl::StatusOr<Florence2VisionConfig> ParseVision(const Json* object, const Json& root, absl::string_view source) {
  Florence2VisionConfig v;  // transformers' Florence2VisionConfig defaults
  const Json empty = Json::object();
  const Fields f(object != nullptr ? *object : empty, "vision_config.", source);
  VIPER_ASSIGN_OR_RETURN(v.in_channels, f.IntOr("in_channels", v.in_channels));
  VIPER_ASSIGN_OR_RETURN(v.depths, f.IntListOr("depths", v.depths));
  if (f.Present("embed_dim")) {
    VIPER_ASSIGN_OR_RETURN(v.embed_dim, f.IntListOr("embed_dim", v.embed_dim));
  } else {  // original remote-code spelling
    VIPER_ASSIGN_OR_RETURN(v.embed_dim, f.IntListOr("dim_embed", v.embed_dim));
  }
  VIPER_ASSIGN_OR_RETURN(v.num_heads, f.IntListOr("num_heads", v.num_heads));
  VIPER_ASSIGN_OR_RETURN(v.num_groups, f.IntListOr("num_groups", v.num_groups));
  VIPER_ASSIGN_OR_RETURN(v.patch_size, f.IntListOr("patch_size", v.patch_size));
  VIPER_ASSIGN_OR_RETURN(v.patch_stride, f.IntListOr("patch_stride", v.patch_stride));
  VIPER_ASSIGN_OR_RETURN(v.patch_padding, f.IntListOr("patch_padding", v.patch_padding));
  VIPER_ASSIGN_OR_RETURN(v.patch_prenorm, f.BoolListOr("patch_prenorm", v.patch_prenorm));
  VIPER_ASSIGN_OR_RETURN(v.window_size, f.IntOr("window_size", v.window_size));
  VIPER_ASSIGN_OR_RETURN(v.mlp_ratio, f.DoubleOr("mlp_ratio", v.mlp_ratio));
  VIPER_ASSIGN_OR_RETURN(v.qkv_bias, f.BoolOr("qkv_bias", v.qkv_bias));
  VIPER_ASSIGN_OR_RETURN(v.activation_function, f.StringOr("activation_function", v.activation_function));
  VIPER_ASSIGN_OR_RETURN(v.drop_path_rate, f.DoubleOr("drop_path_rate", v.drop_path_rate));
  if (f.Present("projection_dim")) {
    VIPER_ASSIGN_OR_RETURN(v.projection_dim, f.IntOr("projection_dim", v.projection_dim));
  } else {
    // Some configs carry it at the top level.
    const Fields top(root, "", source);
    VIPER_ASSIGN_OR_RETURN(v.projection_dim, top.IntOr("projection_dim", v.projection_dim));
  }
  VIPER_ASSIGN_OR_RETURN(v.max_temporal_embeddings, f.IntOr("max_temporal_embeddings", v.max_temporal_embeddings));
  VIPER_ASSIGN_OR_RETURN(const Json* temporal, f.ObjectOrNull("visual_temporal_embedding"));
  if (!f.Present("max_temporal_embeddings") && temporal != nullptr) {
    const Fields t(*temporal, "vision_config.visual_temporal_embedding.", source);
    VIPER_ASSIGN_OR_RETURN(v.max_temporal_embeddings, t.IntOr("max_temporal_embeddings", v.max_temporal_embeddings));
  }
  VIPER_ASSIGN_OR_RETURN(v.max_position_embeddings, f.IntOr("max_position_embeddings", v.max_position_embeddings));
  VIPER_ASSIGN_OR_RETURN(const Json* pos, f.ObjectOrNull("image_pos_embed"));
  if (!f.Present("max_position_embeddings") && pos != nullptr) {
    const Fields p(*pos, "vision_config.image_pos_embed.", source);
    VIPER_ASSIGN_OR_RETURN(v.max_position_embeddings, p.IntOr("max_pos_embeddings", v.max_position_embeddings));
  }
  return v;
}

absl::StatusOr<Florence2TextConfig> ParseText(const Json* object, absl::string_view source) {
  Florence2TextConfig t;  // BartConfig defaults
  t.forced_eos_token_id = 2;
  const Json empty = Json::object();
  const Fields f(object != nullptr ? *object : empty, "text_config.", source);
  VIPER_ASSIGN_OR_RETURN(t.model_type, f.StringOr("model_type", t.model_type));
  if (t.model_type != "bart" && t.model_type != "florence2_language") {
    return absl::UnimplementedError(absl::StrCat("text_config.model_type '", t.model_type, "' in ", source,
                                                 " is not supported (bart or florence2_language)"));
  }
  VIPER_ASSIGN_OR_RETURN(t.vocab_size, f.IntOr("vocab_size", t.vocab_size));
  VIPER_ASSIGN_OR_RETURN(t.d_model, f.IntOr("d_model", t.d_model));
  VIPER_ASSIGN_OR_RETURN(t.encoder_layers, f.IntOr("encoder_layers", t.encoder_layers));
  VIPER_ASSIGN_OR_RETURN(t.decoder_layers, f.IntOr("decoder_layers", t.decoder_layers));
  VIPER_ASSIGN_OR_RETURN(t.encoder_attention_heads, f.IntOr("encoder_attention_heads", t.encoder_attention_heads));
  VIPER_ASSIGN_OR_RETURN(t.decoder_attention_heads, f.IntOr("decoder_attention_heads", t.decoder_attention_heads));
  VIPER_ASSIGN_OR_RETURN(t.encoder_ffn_dim, f.IntOr("encoder_ffn_dim", t.encoder_ffn_dim));
  VIPER_ASSIGN_OR_RETURN(t.decoder_ffn_dim, f.IntOr("decoder_ffn_dim", t.decoder_ffn_dim));
  VIPER_ASSIGN_OR_RETURN(t.max_position_embeddings, f.IntOr("max_position_embeddings", t.max_position_embeddings));
  VIPER_ASSIGN_OR_RETURN(t.activation_function, f.StringOr("activation_function", t.activation_function));
  VIPER_ASSIGN_OR_RETURN(t.scale_embedding, f.BoolOr("scale_embedding", t.scale_embedding));
  VIPER_ASSIGN_OR_RETURN(t.pad_token_id, f.IntOr("pad_token_id", t.pad_token_id));
  VIPER_ASSIGN_OR_RETURN(t.bos_token_id, f.IntOr("bos_token_id", t.bos_token_id));
  VIPER_ASSIGN_OR_RETURN(t.eos_token_id, f.IntOr("eos_token_id", t.eos_token_id));
  VIPER_ASSIGN_OR_RETURN(t.decoder_start_token_id, f.IntOr("decoder_start_token_id", t.decoder_start_token_id));
  VIPER_ASSIGN_OR_RETURN(t.forced_bos_token_id, f.OptionalInt("forced_bos_token_id"));
  if (object != nullptr && object->contains("forced_eos_token_id")) {
    VIPER_ASSIGN_OR_RETURN(t.forced_eos_token_id, f.OptionalInt("forced_eos_token_id"));
  }
  return t;
}

absl::Status ParsePreprocessor(const std::string& path, Florence2Config& config) {
  VIPER_ASSIGN_OR_RETURN(std::string text, ReadTextFile(path));
  Json root;
  try {
    root = Json::parse(text);
  } catch (const Json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(path, " is not valid JSON: ", e.what()));
  }
  if (!root.is_object()) return absl::InvalidArgumentError(absl::StrCat(path, " is not a JSON object"));
  const Fields f(root, "", path);
  VIPER_ASSIGN_OR_RETURN(const Json* size, f.ObjectOrNull("size"));
  if (size != nullptr) {
    const Fields s(*size, "size.", path);
    VIPER_ASSIGN_OR_RETURN(config.image_height, s.IntOr("height", config.image_height));
    VIPER_ASSIGN_OR_RETURN(config.image_width, s.IntOr("width", config.image_width));
  }
  for (const char* key : {"image_mean", "image_std"}) {
    const Json* v = f.Find(key);
    if (v == nullptr) continue;
    if (!v->is_array() || v->size() != 3) return f.WrongType(key, "a list of 3 numbers", *v);
    auto& dst = std::string(key) == "image_mean" ? config.image_mean : config.image_std;
    for (size_t i = 0; i < 3; ++i) {
      if (!(*v)[i].is_number()) return f.WrongType(key, "a list of 3 numbers", *v);
      dst[i] = (*v)[i].get<double>();
    }
  }
  if (config.image_height <= 0 || config.image_width <= 0) {
    return absl::InvalidArgumentError(absl::StrCat("size in ", path, " must be positive"));
  }
  for (double s : config.image_std) {
    if (!(s > 0)) return absl::InvalidArgumentError(absl::StrCat("image_std in ", path, " must be positive"));
  }
  return absl::OkStatus();
}

}  // namespace

double Florence2TextConfig::embed_scale() const {
  return scale_embedding ? std::sqrt(static_cast<double>(d_model)) : 1.0;
}

int64_t Florence2Config::FeatureSide(int64_t side) const {
  for (int64_t i = 0; i < vision.num_stages(); ++i) {
    side = (side + 2 * vision.patch_padding[i] - vision.patch_size[i]) / vision.patch_stride[i] + 1;
  }
  return side;
}

int64_t Florence2Config::NumImageTokens(int64_t height, int64_t width) const {
  return 1 + FeatureSide(height) * FeatureSide(width);
}

absl::StatusOr<Florence2Config> ParseFlorence2Config(absl::string_view json_text, absl::string_view source) {
  Json root;
  try {
    root = Json::parse(json_text.begin(), json_text.end());
  } catch (const Json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(source, " is not valid JSON: ", e.what()));
  }
  if (!root.is_object()) return absl::InvalidArgumentError(absl::StrCat(source, " is not a JSON object"));
  const Fields f(root, "", source);
  if (!f.Present("model_type")) {
    return absl::InvalidArgumentError(absl::StrCat("missing field 'model_type' in ", source));
  }
  VIPER_ASSIGN_OR_RETURN(std::string model_type, f.StringOr("model_type", ""));
  if (model_type != "florence2") {
    return absl::InvalidArgumentError(
        absl::StrCat("field 'model_type' in ", source, " is '", model_type, "', expected 'florence2'"));
  }
  Florence2Config config;
  VIPER_ASSIGN_OR_RETURN(const Json* vision, f.ObjectOrNull("vision_config"));
  VIPER_ASSIGN_OR_RETURN(const Json* text, f.ObjectOrNull("text_config"));
  VIPER_ASSIGN_OR_RETURN(config.vision, ParseVision(vision, root, source));
  VIPER_ASSIGN_OR_RETURN(config.text, ParseText(text, source));
  VIPER_ASSIGN_OR_RETURN(config.image_token_id, f.IntOr("image_token_id", config.image_token_id));
  VIPER_ASSIGN_OR_RETURN(config.tie_word_embeddings, f.BoolOr("tie_word_embeddings", true));
  // transformers 5 writes `dtype`; earlier versions `torch_dtype`.
  VIPER_ASSIGN_OR_RETURN(config.torch_dtype, f.StringOr("torch_dtype", ""));
  if (config.torch_dtype.empty()) {
    VIPER_ASSIGN_OR_RETURN(config.torch_dtype, f.StringOr("dtype", ""));
  }
  VIPER_RETURN_IF_ERROR(ValidateFlorence2Config(config, source));
  return config;
}

absl::Status ValidateFlorence2Config(const Florence2Config& c, absl::string_view source) {
  const Florence2VisionConfig& v = c.vision;
  const int64_t stages = v.num_stages();
  if (stages == 0) return Invalid(source, "vision_config.embed_dim", "must list at least one stage");
  auto same_length = [&](absl::string_view name, size_t n) -> absl::Status {
    if (static_cast<int64_t>(n) == stages) return absl::OkStatus();
    return Invalid(source, absl::StrCat("vision_config.", name),
                   absl::StrCat("has ", n, " entries but embed_dim has ", stages, " stages"));
  };
  VIPER_RETURN_IF_ERROR(same_length("depths", v.depths.size()));
  VIPER_RETURN_IF_ERROR(same_length("num_heads", v.num_heads.size()));
  VIPER_RETURN_IF_ERROR(same_length("num_groups", v.num_groups.size()));
  VIPER_RETURN_IF_ERROR(same_length("patch_size", v.patch_size.size()));
  VIPER_RETURN_IF_ERROR(same_length("patch_stride", v.patch_stride.size()));
  VIPER_RETURN_IF_ERROR(same_length("patch_padding", v.patch_padding.size()));
  VIPER_RETURN_IF_ERROR(same_length("patch_prenorm", v.patch_prenorm.size()));
  VIPER_RETURN_IF_ERROR(Positive(source, "vision_config.in_channels", v.in_channels));
  for (int64_t i = 0; i < stages; ++i) {
    auto name = [&](absl::string_view field) { return absl::StrCat("vision_config.", field, "[", i, "]"); };
    if (v.depths[i] < 0) return Invalid(source, name("depths"), "must not be negative");
    VIPER_RETURN_IF_ERROR(Positive(source, name("embed_dim"), v.embed_dim[i]));
    VIPER_RETURN_IF_ERROR(Positive(source, name("num_heads"), v.num_heads[i]));
    VIPER_RETURN_IF_ERROR(Positive(source, name("num_groups"), v.num_groups[i]));
    VIPER_RETURN_IF_ERROR(Positive(source, name("patch_size"), v.patch_size[i]));
    VIPER_RETURN_IF_ERROR(Positive(source, name("patch_stride"), v.patch_stride[i]));
    if (v.patch_padding[i] < 0) return Invalid(source, name("patch_padding"), "must not be negative");
    if (v.embed_dim[i] % v.num_heads[i] != 0) {
      return Invalid(source, name("num_heads"),
                     absl::StrCat("= ", v.num_heads[i], " does not divide embed_dim ", v.embed_dim[i]));
    }
    if (v.embed_dim[i] % v.num_groups[i] != 0) {
      return Invalid(source, name("num_groups"),
                     absl::StrCat("= ", v.num_groups[i], " does not divide embed_dim ", v.embed_dim[i]));
    }
  }
  VIPER_RETURN_IF_ERROR(Positive(source, "vision_config.window_size", v.window_size));
  if (!(v.mlp_ratio > 0) || !std::isfinite(v.mlp_ratio)) {
    return Invalid(source, "vision_config.mlp_ratio", "must be a positive number");
  }
  for (int64_t i = 0; i < stages; ++i) {
    if (v.mlp_hidden(i) <= 0) return Invalid(source, "vision_config.mlp_ratio", "gives an empty MLP");
  }
  if (v.activation_function != "gelu") {
    return absl::UnimplementedError(absl::StrCat("vision_config.activation_function '", v.activation_function,
                                                 "' in ", source, " is not supported (only gelu)"));
  }
  VIPER_RETURN_IF_ERROR(Positive(source, "vision_config.projection_dim", v.projection_dim));
  VIPER_RETURN_IF_ERROR(Positive(source, "vision_config.max_temporal_embeddings", v.max_temporal_embeddings));
  VIPER_RETURN_IF_ERROR(Positive(source, "vision_config.max_position_embeddings", v.max_position_embeddings));
  if (v.out_dim() % 2 != 0) {
    return Invalid(source, absl::StrCat("vision_config.embed_dim[", stages - 1, "]"),
                   "must be even (the sinusoidal temporal table interleaves sin and cos)");
  }

  const Florence2TextConfig& t = c.text;
  VIPER_RETURN_IF_ERROR(Positive(source, "text_config.vocab_size", t.vocab_size));
  VIPER_RETURN_IF_ERROR(Positive(source, "text_config.d_model", t.d_model));
  // No encoder layers is valid BART (the decoder then attends to the embedded inputs).
  VIPER_RETURN_IF_ERROR(NonNegative(source, "text_config.encoder_layers", t.encoder_layers));
  VIPER_RETURN_IF_ERROR(Positive(source, "text_config.decoder_layers", t.decoder_layers));
  VIPER_RETURN_IF_ERROR(Positive(source, "text_config.encoder_attention_heads", t.encoder_attention_heads));
  VIPER_RETURN_IF_ERROR(Positive(source, "text_config.decoder_attention_heads", t.decoder_attention_heads));
  VIPER_RETURN_IF_ERROR(Positive(source, "text_config.encoder_ffn_dim", t.encoder_ffn_dim));
  VIPER_RETURN_IF_ERROR(Positive(source, "text_config.decoder_ffn_dim", t.decoder_ffn_dim));
  VIPER_RETURN_IF_ERROR(Positive(source, "text_config.max_position_embeddings", t.max_position_embeddings));
  if (t.d_model % t.encoder_attention_heads != 0) {
    return Invalid(source, "text_config.encoder_attention_heads",
                   absl::StrCat("= ", t.encoder_attention_heads, " does not divide d_model ", t.d_model));
  }
  if (t.d_model % t.decoder_attention_heads != 0) {
    return Invalid(source, "text_config.decoder_attention_heads",
                   absl::StrCat("= ", t.decoder_attention_heads, " does not divide d_model ", t.d_model));
  }
  if (t.activation_function != "gelu") {
    return absl::UnimplementedError(absl::StrCat("text_config.activation_function '", t.activation_function,
                                                 "' in ", source, " is not supported (only gelu)"));
  }
  if (!(t.layer_norm_eps > 0)) return Invalid(source, "text_config.layer_norm_eps", "must be positive");
  VIPER_RETURN_IF_ERROR(InVocab(source, "text_config.bos_token_id", t.bos_token_id, t.vocab_size));
  VIPER_RETURN_IF_ERROR(InVocab(source, "text_config.eos_token_id", t.eos_token_id, t.vocab_size));
  VIPER_RETURN_IF_ERROR(InVocab(source, "text_config.pad_token_id", t.pad_token_id, t.vocab_size));
  VIPER_RETURN_IF_ERROR(
      InVocab(source, "text_config.decoder_start_token_id", t.decoder_start_token_id, t.vocab_size));
  if (t.forced_bos_token_id.has_value()) {
    VIPER_RETURN_IF_ERROR(InVocab(source, "text_config.forced_bos_token_id", *t.forced_bos_token_id, t.vocab_size));
  }
  if (t.forced_eos_token_id.has_value()) {
    VIPER_RETURN_IF_ERROR(InVocab(source, "text_config.forced_eos_token_id", *t.forced_eos_token_id, t.vocab_size));
  }
  if (v.projection_dim != t.d_model) {
    return Invalid(source, "vision_config.projection_dim",
                   absl::StrCat("= ", v.projection_dim, " must equal text_config.d_model ", t.d_model,
                                " (image tokens enter the text encoder)"));
  }
  // The image token is replaced by features before embedding, so it may lie past the vocabulary.
  if (c.image_token_id < 0) return Invalid(source, "image_token_id", "must not be negative");
  if (c.image_height <= 0 || c.image_width <= 0) return Invalid(source, "image size", "must be positive");
  return absl::OkStatus();
}

absl::StatusOr<Florence2Config> LoadFlorence2Config(const std::string& path_or_folder) {
  std::error_code ec;
  std::string path = path_or_folder;
  std::string preprocessor;
  if (std::filesystem::is_directory(path_or_folder, ec)) {
    path = (std::filesystem::path(path_or_folder) / "config.json").string();
    preprocessor = (std::filesystem::path(path_or_folder) / "preprocessor_config.json").string();
  }
  VIPER_ASSIGN_OR_RETURN(std::string text, ReadTextFile(path));
  VIPER_ASSIGN_OR_RETURN(Florence2Config config, ParseFlorence2Config(text, path));
  if (!preprocessor.empty() && std::filesystem::exists(preprocessor, ec)) {
    VIPER_RETURN_IF_ERROR(ParsePreprocessor(preprocessor, config));
  }
  return config;
}

std::string Florence2ConfigToJson(const Florence2Config& c) {
  const Florence2VisionConfig& v = c.vision;
  Json vision = Json::object();
  vision["model_type"] = "florence_vision";
  vision["in_channels"] = v.in_channels;
  vision["depths"] = v.depths;
  vision["embed_dim"] = v.embed_dim;
  vision["num_heads"] = v.num_heads;
  vision["num_groups"] = v.num_groups;
  vision["patch_size"] = v.patch_size;
  vision["patch_stride"] = v.patch_stride;
  vision["patch_padding"] = v.patch_padding;
  Json prenorm = Json::array();
  for (bool b : v.patch_prenorm) prenorm.push_back(b);
  vision["patch_prenorm"] = prenorm;
  vision["window_size"] = v.window_size;
  vision["mlp_ratio"] = v.mlp_ratio;
  vision["qkv_bias"] = v.qkv_bias;
  vision["activation_function"] = v.activation_function;
  vision["drop_path_rate"] = v.drop_path_rate;
  vision["projection_dim"] = v.projection_dim;
  vision["max_temporal_embeddings"] = v.max_temporal_embeddings;
  vision["max_position_embeddings"] = v.max_position_embeddings;
  vision["initializer_range"] = 0.02;

  const Florence2TextConfig& t = c.text;
  Json text = Json::object();
  text["model_type"] = "bart";  // the native layout's language model is a BartModel
  text["vocab_size"] = t.vocab_size;
  text["d_model"] = t.d_model;
  text["encoder_layers"] = t.encoder_layers;
  text["decoder_layers"] = t.decoder_layers;
  text["num_hidden_layers"] = t.encoder_layers;
  text["encoder_attention_heads"] = t.encoder_attention_heads;
  text["decoder_attention_heads"] = t.decoder_attention_heads;
  text["encoder_ffn_dim"] = t.encoder_ffn_dim;
  text["decoder_ffn_dim"] = t.decoder_ffn_dim;
  text["max_position_embeddings"] = t.max_position_embeddings;
  text["activation_function"] = t.activation_function;
  text["scale_embedding"] = t.scale_embedding;
  text["pad_token_id"] = t.pad_token_id;
  text["bos_token_id"] = t.bos_token_id;
  text["eos_token_id"] = t.eos_token_id;
  text["decoder_start_token_id"] = t.decoder_start_token_id;
  text["forced_bos_token_id"] = t.forced_bos_token_id.has_value() ? Json(*t.forced_bos_token_id) : Json(nullptr);
  text["forced_eos_token_id"] = t.forced_eos_token_id.has_value() ? Json(*t.forced_eos_token_id) : Json(nullptr);
  text["is_encoder_decoder"] = true;
  text["dropout"] = 0.1;
  text["attention_dropout"] = 0.0;
  text["activation_dropout"] = 0.0;
  text["init_std"] = 0.02;
  text["use_cache"] = true;

  Json j = Json::object();
  j["architectures"] = Json::array({"Florence2ForConditionalGeneration"});
  j["model_type"] = "florence2";
  j["vision_config"] = vision;
  j["text_config"] = text;
  j["image_token_id"] = c.image_token_id;
  j["is_encoder_decoder"] = true;
  j["tie_word_embeddings"] = c.tie_word_embeddings;
  j["torch_dtype"] = c.torch_dtype.empty() ? "float32" : c.torch_dtype;
  j["transformers_version"] = kTransformersVersion;
  return j.dump(2) + "\n";
}

absl::Status WriteFlorence2Config(const Florence2Config& config, const std::string& path) {
  VIPER_RETURN_IF_ERROR(ValidateFlorence2Config(config, path));
  return WriteFileAtomically(path, Florence2ConfigToJson(config));
}

Florence2Config Florence2BaseConfig() {
  Florence2Config c;  // vision defaults are the base DaViT
  c.vision.projection_dim = 768;
  c.text.vocab_size = 51328;
  c.text.d_model = 768;
  c.text.encoder_layers = 6;
  c.text.decoder_layers = 6;
  c.text.encoder_attention_heads = 12;
  c.text.decoder_attention_heads = 12;
  c.text.encoder_ffn_dim = 3072;
  c.text.decoder_ffn_dim = 3072;
  c.text.max_position_embeddings = 1024;
  c.text.forced_bos_token_id = 0;
  c.text.forced_eos_token_id = 2;
  c.image_token_id = 51289;
  c.torch_dtype = "float32";
  return c;
}

Florence2Config TinyFlorence2Config(int64_t vocab_size, int64_t d_model, int64_t layers, int64_t heads,
                                    int64_t ffn_dim, int64_t window_size) {
  Florence2Config c;
  c.vision.depths = {1, 1, 1, 1};
  c.vision.embed_dim = {8, 16, 24, 32};
  c.vision.num_heads = {2, 2, 4, 4};
  c.vision.num_groups = {2, 2, 4, 4};
  c.vision.window_size = window_size;
  c.vision.projection_dim = d_model;
  c.text.vocab_size = vocab_size;
  c.text.d_model = d_model;
  c.text.encoder_layers = layers;
  c.text.decoder_layers = layers;
  c.text.encoder_attention_heads = heads;
  c.text.decoder_attention_heads = heads;
  c.text.encoder_ffn_dim = ffn_dim;
  c.text.decoder_ffn_dim = ffn_dim;
  c.text.max_position_embeddings = 1024;
  c.text.forced_bos_token_id = 0;
  c.text.forced_eos_token_id = 2;
  c.image_token_id = vocab_size - 1;
  c.torch_dtype = "float32";
  return c;
}

}  // namespace viper::models
