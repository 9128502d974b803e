#include "models/formats/hf_config.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <filesystem>
#include <limits>
#include <nlohmann/json.hpp>

#include "common/file_io.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/status_macros.h"

namespace viper::models {
namespace {

using Json = nlohmann::json;

// Written as transformers_version: the first release whose LlamaConfig reads both head_dim and
// llama3 rope scaling.
constexpr char kTransformersVersion[] = "4.45.0";

// Typed field access with errors that name the field and the file.
class FieldReader {
 public:
  FieldReader(const Json& object, std::string prefix, absl::string_view source)
      : object_(object), prefix_(std::move(prefix)), source_(source) {}

  // Absent and null are the same: transformers writes null for unset optional fields.
  const Json* Find(absl::string_view field) const {
    auto it = object_.find(std::string(field));
    if (it == object_.end() || it->is_null()) return nullptr;
    return &*it;
  }
  bool Present(absl::string_view field) const { return Find(field) != nullptr; }

  std::string Name(absl::string_view field) const { return absl::StrCat(prefix_, field); }

  absl::Status Missing(absl::string_view field) const {
    return absl::InvalidArgumentError(
        absl::StrCat("missing field '", Name(field), "' in ", source_));
  }
  absl::Status WrongType(absl::string_view field, absl::string_view want, const Json& got) const {
    return absl::InvalidArgumentError(absl::StrCat("field '", Name(field), "' in ", source_,
                                                   " must be ", want, ", got ", got.dump()));
  }

  absl::StatusOr<int64_t> IntValue(absl::string_view field, const Json& value) const {
    if (!value.is_number_integer() ||
        (value.is_number_unsigned() &&
         value.get<uint64_t>() > static_cast<uint64_t>(std::numeric_limits<int64_t>::max()))) {
      return WrongType(field, "an integer", value);
    }
    return value.get<int64_t>();
  }
  absl::StatusOr<int64_t> Int(absl::string_view field) const {
    const Json* value = Find(field);
    if (value == nullptr) return Missing(field);
    return IntValue(field, *value);
  }
  absl::StatusOr<std::optional<int64_t>> OptionalInt(absl::string_view field) const {
    const Json* value = Find(field);
    if (value == nullptr) return std::optional<int64_t>();
    VIPER_ASSIGN_OR_RETURN(int64_t v, IntValue(field, *value));
    return std::optional<int64_t>(v);
  }
  absl::StatusOr<double> Double(absl::string_view field) const {
    const Json* value = Find(field);
    if (value == nullptr) return Missing(field);
    if (!value->is_number()) return WrongType(field, "a number", *value);
    return value->get<double>();
  }
  absl::StatusOr<double> DoubleOr(absl::string_view field, double fallback) const {
    if (!Present(field)) return fallback;
    return Double(field);
  }
  absl::StatusOr<bool> BoolOr(absl::string_view field, bool fallback) const {
    const Json* value = Find(field);
    if (value == nullptr) return fallback;
    if (!value->is_boolean()) return WrongType(field, "true or false", *value);
    return value->get<bool>();
  }
  absl::StatusOr<std::string> StringOr(absl::string_view field, std::string fallback) const {
    const Json* value = Find(field);
    if (value == nullptr) return fallback;
    if (!value->is_string()) return WrongType(field, "a string", *value);
    return value->get<std::string>();
  }

 private:
  const Json& object_;
  std::string prefix_;
  absl::string_view source_;
};

// A bias flag Llama/Mistral may carry; only false is implemented.
absl::Status RequireNoBias(const FieldReader& reader, absl::string_view field,
                           absl::string_view source) {
  VIPER_ASSIGN_OR_RETURN(bool bias, reader.BoolOr(field, false));
  if (bias) {
    return absl::UnimplementedError(absl::StrCat(
        field, "=true in ", source, " is not supported (projections here have no bias)"));
  }
  return absl::OkStatus();
}

// Reads `rope_scaling` or the scaling part of `rope_parameters` (`field` says which).
absl::StatusOr<std::optional<RopeScaling>> ParseRopeScaling(const Json& value,
                                                            absl::string_view field,
                                                            absl::string_view source) {
  if (!value.is_object()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "field '", field, "' in ", source, " must be an object or null, got ", value.dump()));
  }
  const FieldReader reader(value, absl::StrCat(field, "."), source);
  // transformers before 4.43 spelled the key `type`.
  VIPER_ASSIGN_OR_RETURN(std::string type, reader.StringOr("rope_type", ""));
  if (type.empty()) {
    VIPER_ASSIGN_OR_RETURN(type, reader.StringOr("type", ""));
  }
  if (type.empty()) return reader.Missing("rope_type");
  if (type == "default") return std::optional<RopeScaling>();
  RopeScaling scaling;
  scaling.rope_type = type;
  if (type == "linear") {
    VIPER_ASSIGN_OR_RETURN(scaling.factor, reader.Double("factor"));
  } else if (type == "llama3") {
    VIPER_ASSIGN_OR_RETURN(scaling.factor, reader.Double("factor"));
    VIPER_ASSIGN_OR_RETURN(scaling.low_freq_factor, reader.Double("low_freq_factor"));
    VIPER_ASSIGN_OR_RETURN(scaling.high_freq_factor, reader.Double("high_freq_factor"));
    VIPER_ASSIGN_OR_RETURN(scaling.original_max_position_embeddings,
                           reader.Int("original_max_position_embeddings"));
  } else {
    return absl::UnimplementedError(absl::StrCat(field, ".rope_type '", type, "' in ", source,
                                                 " is not supported (llama3, linear or none)"));
  }
  return std::optional<RopeScaling>(scaling);
}

absl::Status Positive(absl::string_view field, int64_t value, absl::string_view source) {
  if (value > 0) return absl::OkStatus();
  return absl::InvalidArgumentError(
      absl::StrCat(field, " in ", source, " must be positive, got ", value));
}

absl::Status PositiveFinite(absl::string_view field, double value, absl::string_view source) {
  if (value > 0 && std::isfinite(value)) return absl::OkStatus();
  return absl::InvalidArgumentError(
      absl::StrCat(field, " in ", source, " must be a positive number, got ", value));
}

absl::Status TokenInVocab(absl::string_view field, int64_t id, const LlamaConfig& config,
                          absl::string_view source) {
  if (id >= 0 && id < config.vocab_size) return absl::OkStatus();
  return absl::InvalidArgumentError(absl::StrCat(
      field, " ", id, " in ", source, " is outside the vocabulary [0, ", config.vocab_size, ")"));
}


}  // namespace

absl::StatusOr<LlamaConfig> ParseLlamaConfig(absl::string_view json_text,
                                             absl::string_view source) {
  Json root;
  try {
    root = Json::parse(json_text.begin(), json_text.end());
  } catch (const Json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(source, " is not valid JSON: ", e.what()));
  }
  if (!root.is_object()) {
    return absl::InvalidArgumentError(absl::StrCat(source, " is not a JSON object"));
  }
  const FieldReader reader(root, "", source);
  LlamaConfig config;

  if (!reader.Present("model_type")) return reader.Missing("model_type");
  VIPER_ASSIGN_OR_RETURN(config.model_type, reader.StringOr("model_type", ""));
  if (config.model_type != "llama" && config.model_type != "mistral") {
    return absl::InvalidArgumentError(absl::StrCat("unknown model_type '", config.model_type,
                                                   "' in ", source,
                                                   " (supported: llama, mistral)"));
  }
  VIPER_RETURN_IF_ERROR(RequireNoBias(reader, "attention_bias", source));
  VIPER_RETURN_IF_ERROR(RequireNoBias(reader, "mlp_bias", source));
  VIPER_ASSIGN_OR_RETURN(std::string act, reader.StringOr("hidden_act", "silu"));
  if (act != "silu") {
    return absl::UnimplementedError(
        absl::StrCat("hidden_act '", act, "' in ", source, " is not supported (only silu)"));
  }

  VIPER_ASSIGN_OR_RETURN(config.vocab_size, reader.Int("vocab_size"));
  VIPER_ASSIGN_OR_RETURN(config.hidden_size, reader.Int("hidden_size"));
  VIPER_ASSIGN_OR_RETURN(config.intermediate_size, reader.Int("intermediate_size"));
  VIPER_ASSIGN_OR_RETURN(config.num_hidden_layers, reader.Int("num_hidden_layers"));
  VIPER_ASSIGN_OR_RETURN(config.num_attention_heads, reader.Int("num_attention_heads"));
  VIPER_ASSIGN_OR_RETURN(config.max_position_embeddings, reader.Int("max_position_embeddings"));
  VIPER_ASSIGN_OR_RETURN(config.rms_norm_eps, reader.Double("rms_norm_eps"));
  VIPER_RETURN_IF_ERROR(Positive("num_attention_heads", config.num_attention_heads, source));

  VIPER_ASSIGN_OR_RETURN(std::optional<int64_t> kv_heads,
                         reader.OptionalInt("num_key_value_heads"));
  config.num_key_value_heads = kv_heads.value_or(config.num_attention_heads);
  VIPER_ASSIGN_OR_RETURN(std::optional<int64_t> head_dim, reader.OptionalInt("head_dim"));
  if (head_dim.has_value()) {
    config.head_dim = *head_dim;
  } else {
    if (config.hidden_size % config.num_attention_heads != 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("hidden_size ", config.hidden_size, " in ", source,
                       " is not divisible by num_attention_heads ", config.num_attention_heads,
                       " (give head_dim explicitly for such a model)"));
    }
    config.head_dim = config.hidden_size / config.num_attention_heads;
  }

  // transformers 5 folds rope_theta and rope_scaling into rope_parameters.
  const Json* rope_parameters = reader.Find("rope_parameters");
  if (reader.Present("rope_theta") || rope_parameters == nullptr) {
    VIPER_ASSIGN_OR_RETURN(config.rope_theta, reader.DoubleOr("rope_theta", 10000.0));
  } else {
    if (!rope_parameters->is_object()) {
      return reader.WrongType("rope_parameters", "an object", *rope_parameters);
    }
    const FieldReader rope_reader(*rope_parameters, "rope_parameters.", source);
    VIPER_ASSIGN_OR_RETURN(config.rope_theta, rope_reader.DoubleOr("rope_theta", 10000.0));
  }
  if (const Json* scaling = reader.Find("rope_scaling"); scaling != nullptr) {
    VIPER_ASSIGN_OR_RETURN(config.rope_scaling, ParseRopeScaling(*scaling, "rope_scaling", source));
  } else if (rope_parameters != nullptr && rope_parameters->is_object()) {
    VIPER_ASSIGN_OR_RETURN(config.rope_scaling,
                           ParseRopeScaling(*rope_parameters, "rope_parameters", source));
  }

  VIPER_ASSIGN_OR_RETURN(config.tie_word_embeddings, reader.BoolOr("tie_word_embeddings", false));
  VIPER_ASSIGN_OR_RETURN(config.sliding_window, reader.OptionalInt("sliding_window"));
  VIPER_ASSIGN_OR_RETURN(config.bos_token_id, reader.OptionalInt("bos_token_id"));
  VIPER_ASSIGN_OR_RETURN(config.pad_token_id, reader.OptionalInt("pad_token_id"));
  if (const Json* eos = reader.Find("eos_token_id"); eos != nullptr) {
    if (eos->is_array()) {
      for (const Json& id : *eos) {
        VIPER_ASSIGN_OR_RETURN(int64_t v, reader.IntValue("eos_token_id", id));
        config.eos_token_ids.push_back(v);
      }
    } else {
      VIPER_ASSIGN_OR_RETURN(int64_t v, reader.IntValue("eos_token_id", *eos));
      config.eos_token_ids.push_back(v);
    }
  }
  // transformers 5 writes `dtype`; earlier versions `torch_dtype`.
  VIPER_ASSIGN_OR_RETURN(config.torch_dtype, reader.StringOr("torch_dtype", ""));
  if (config.torch_dtype.empty()) {
    VIPER_ASSIGN_OR_RETURN(config.torch_dtype, reader.StringOr("dtype", ""));
  }

  VIPER_RETURN_IF_ERROR(ValidateLlamaConfig(config, source));
  return config;
}

absl::Status ValidateLlamaConfig(const LlamaConfig& config, absl::string_view source) {
  if (config.model_type != "llama" && config.model_type != "mistral") {
    return absl::InvalidArgumentError(
        absl::StrCat("unknown model_type '", config.model_type, "' in ", source));
  }
  VIPER_RETURN_IF_ERROR(Positive("vocab_size", config.vocab_size, source));
  VIPER_RETURN_IF_ERROR(Positive("hidden_size", config.hidden_size, source));
  VIPER_RETURN_IF_ERROR(Positive("intermediate_size", config.intermediate_size, source));
  VIPER_RETURN_IF_ERROR(Positive("num_hidden_layers", config.num_hidden_layers, source));
  VIPER_RETURN_IF_ERROR(Positive("num_attention_heads", config.num_attention_heads, source));
  VIPER_RETURN_IF_ERROR(Positive("num_key_value_heads", config.num_key_value_heads, source));
  VIPER_RETURN_IF_ERROR(Positive("head_dim", config.head_dim, source));
  VIPER_RETURN_IF_ERROR(
      Positive("max_position_embeddings", config.max_position_embeddings, source));
  if (config.num_attention_heads % config.num_key_value_heads != 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("num_attention_heads ", config.num_attention_heads, " in ", source,
                     " is not divisible by num_key_value_heads ", config.num_key_value_heads));
  }
  // Rotate-half RoPE splits each head in two.
  if (config.head_dim % 2 != 0) {
    return absl::InvalidArgumentError(absl::StrCat("head_dim ", config.head_dim, " in ", source,
                                                   " must be even for rotary embeddings"));
  }
  VIPER_RETURN_IF_ERROR(PositiveFinite("rms_norm_eps", config.rms_norm_eps, source));
  VIPER_RETURN_IF_ERROR(PositiveFinite("rope_theta", config.rope_theta, source));
  if (config.rope_scaling.has_value()) {
    const RopeScaling& s = *config.rope_scaling;
    if (s.rope_type != "llama3" && s.rope_type != "linear") {
      return absl::UnimplementedError(absl::StrCat("rope_scaling.rope_type '", s.rope_type, "' in ",
                                                   source, " is not supported"));
    }
    VIPER_RETURN_IF_ERROR(PositiveFinite("rope_scaling.factor", s.factor, source));
    if (s.rope_type == "llama3") {
      VIPER_RETURN_IF_ERROR(
          PositiveFinite("rope_scaling.low_freq_factor", s.low_freq_factor, source));
      VIPER_RETURN_IF_ERROR(
          PositiveFinite("rope_scaling.high_freq_factor", s.high_freq_factor, source));
      VIPER_RETURN_IF_ERROR(Positive("rope_scaling.original_max_position_embeddings",
                                     s.original_max_position_embeddings, source));
      // The smoothing band divides by (high - low).
      if (!(s.high_freq_factor > s.low_freq_factor)) {
        return absl::InvalidArgumentError(
            absl::StrCat("rope_scaling.high_freq_factor ", s.high_freq_factor, " in ", source,
                         " must exceed rope_scaling.low_freq_factor ", s.low_freq_factor));
      }
    }
  }
  if (config.sliding_window.has_value()) {
    VIPER_RETURN_IF_ERROR(Positive("sliding_window", *config.sliding_window, source));
  }
  if (config.bos_token_id.has_value()) {
    VIPER_RETURN_IF_ERROR(TokenInVocab("bos_token_id", *config.bos_token_id, config, source));
  }
  for (int64_t id : config.eos_token_ids) {
    VIPER_RETURN_IF_ERROR(TokenInVocab("eos_token_id", id, config, source));
  }
  // Some published configs use pad_token_id -1 for "none"; only an id past the vocabulary is wrong.
  if (config.pad_token_id.has_value() && *config.pad_token_id >= config.vocab_size) {
    return absl::InvalidArgumentError(absl::StrCat("pad_token_id ", *config.pad_token_id, " in ",
                                                   source, " is outside the vocabulary"));
  }
  return absl::OkStatus();
}

absl::StatusOr<LlamaConfig> LoadLlamaConfig(const std::string& path_or_folder) {
  std::error_code ec;
  std::string path = path_or_folder;
  if (std::filesystem::is_directory(path_or_folder, ec)) {
    path = (std::filesystem::path(path_or_folder) / "config.json").string();
  }
  VIPER_ASSIGN_OR_RETURN(std::string text, ReadTextFile(path));
  return ParseLlamaConfig(text, path);
}

std::string LlamaConfigToJson(const LlamaConfig& config) {
  const bool mistral = config.model_type == "mistral";
  // nlohmann::json keeps keys sorted, as transformers' to_json_string(sort_keys=True) does.
  Json j = Json::object();
  j["architectures"] = Json::array({mistral ? "MistralForCausalLM" : "LlamaForCausalLM"});
  j["model_type"] = config.model_type;
  j["attention_bias"] = false;
  j["attention_dropout"] = 0.0;
  j["hidden_act"] = "silu";
  j["initializer_range"] = 0.02;
  j["use_cache"] = true;
  j["transformers_version"] = kTransformersVersion;
  j["vocab_size"] = config.vocab_size;
  j["hidden_size"] = config.hidden_size;
  j["intermediate_size"] = config.intermediate_size;
  j["num_hidden_layers"] = config.num_hidden_layers;
  j["num_attention_heads"] = config.num_attention_heads;
  j["num_key_value_heads"] = config.num_key_value_heads;
  j["head_dim"] = config.head_dim;
  j["max_position_embeddings"] = config.max_position_embeddings;
  j["rms_norm_eps"] = config.rms_norm_eps;
  j["rope_theta"] = config.rope_theta;
  j["tie_word_embeddings"] = config.tie_word_embeddings;
  if (!mistral) {
    j["mlp_bias"] = false;
    j["pretraining_tp"] = 1;
  }
  if (config.rope_scaling.has_value()) {
    const RopeScaling& s = *config.rope_scaling;
    Json scaling = Json::object();
    scaling["factor"] = s.factor;
    if (s.rope_type == "llama3") {
      scaling["rope_type"] = s.rope_type;
      scaling["low_freq_factor"] = s.low_freq_factor;
      scaling["high_freq_factor"] = s.high_freq_factor;
      scaling["original_max_position_embeddings"] = s.original_max_position_embeddings;
    } else {
      // transformers < 4.43 demands exactly {type, factor}; later versions accept `type` too.
      scaling["type"] = s.rope_type;
    }
    j["rope_scaling"] = std::move(scaling);
  } else if (!mistral) {
    j["rope_scaling"] = nullptr;
  }
  if (config.sliding_window.has_value()) {
    j["sliding_window"] = *config.sliding_window;
  } else if (mistral) {
    j["sliding_window"] = nullptr;
  }
  j["bos_token_id"] = config.bos_token_id.has_value() ? Json(*config.bos_token_id) : Json();
  if (config.eos_token_ids.size() == 1) {
    j["eos_token_id"] = config.eos_token_ids[0];
  } else if (config.eos_token_ids.empty()) {
    j["eos_token_id"] = nullptr;
  } else {
    j["eos_token_id"] = config.eos_token_ids;
  }
  if (config.pad_token_id.has_value()) j["pad_token_id"] = *config.pad_token_id;
  if (!config.torch_dtype.empty()) j["torch_dtype"] = config.torch_dtype;
  return j.dump(2) + "\n";
}

absl::Status WriteLlamaConfig(const LlamaConfig& config, const std::string& path) {
  VIPER_RETURN_IF_ERROR(ValidateLlamaConfig(config, path));
  return WriteFileAtomically(path, LlamaConfigToJson(config));
}

LlamaConfig TinyLlamaConfig(int64_t vocab_size, int64_t hidden_size, int64_t num_layers,
                            int64_t num_heads, int64_t num_kv_heads, int64_t intermediate_size) {
  LlamaConfig c;
  c.model_type = "llama";
  c.vocab_size = vocab_size;
  c.hidden_size = hidden_size;
  c.intermediate_size = intermediate_size;
  c.num_hidden_layers = num_layers;
  c.num_attention_heads = num_heads;
  c.num_key_value_heads = num_kv_heads;
  c.head_dim = num_heads > 0 ? hidden_size / num_heads : 0;
  c.max_position_embeddings = 2048;
  c.rms_norm_eps = 1e-5;
  c.rope_theta = 10000.0;
  c.tie_word_embeddings = false;
  if (vocab_size > 1) c.bos_token_id = 1;
  if (vocab_size > 2) c.eos_token_ids = {2};
  c.torch_dtype = "float32";
  return c;
}

LlamaConfig Llama32_1BShape() {
  LlamaConfig c;
  c.model_type = "llama";
  c.vocab_size = 128256;
  c.hidden_size = 2048;
  c.intermediate_size = 8192;
  c.num_hidden_layers = 16;
  c.num_attention_heads = 32;
  c.num_key_value_heads = 8;
  c.head_dim = 64;
  c.max_position_embeddings = 131072;
  c.rms_norm_eps = 1e-5;
  c.rope_theta = 500000.0;
  c.rope_scaling = RopeScaling{"llama3", 32.0, 1.0, 4.0, 8192};
  c.tie_word_embeddings = true;
  c.bos_token_id = 128000;
  c.eos_token_ids = {128001};
  c.torch_dtype = "bfloat16";
  return c;
}

LlamaConfig Mistral7BShape() {
  LlamaConfig c;
  c.model_type = "mistral";
  c.vocab_size = 32000;
  c.hidden_size = 4096;
  c.intermediate_size = 14336;
  c.num_hidden_layers = 32;
  c.num_attention_heads = 32;
  c.num_key_value_heads = 8;
  c.head_dim = 128;
  c.max_position_embeddings = 32768;
  c.rms_norm_eps = 1e-5;
  c.rope_theta = 10000.0;
  c.sliding_window = 4096;
  c.tie_word_embeddings = false;
  c.bos_token_id = 1;
  c.eos_token_ids = {2};
  c.torch_dtype = "bfloat16";
  return c;
}

}  // namespace viper::models
