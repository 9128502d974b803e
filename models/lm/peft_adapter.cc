#include "models/lm/peft_adapter.h"

#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <type_traits>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/status_macros.h"
#include "nlohmann/json.hpp"
#include "models/formats/safetensors.h"

namespace viper::models {

using nlohmann::json;

absl::Status SaveAdapter(const LlamaModelImpl& model, const std::string& dir, const std::string& base_model_name) {
  if (!model.has_lora()) return absl::FailedPreconditionError("SaveAdapter: the model has no LoRA");
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create ", dir, ": ", ec.message()));
  const LoraOptions& o = model.lora_options();
  // The fields PEFT (0.10+) writes for a LoRA adapter.
  json config = {{"alpha_pattern", json::object()},
                 {"auto_mapping", nullptr},
                 {"base_model_name_or_path", base_model_name},
                 {"bias", "none"},
                 {"fan_in_fan_out", false},
                 {"inference_mode", true},
                 {"init_lora_weights", true},
                 {"layer_replication", nullptr},
                 {"layers_pattern", nullptr},
                 {"layers_to_transform", nullptr},
                 {"loftq_config", json::object()},
                 {"lora_alpha", o.alpha},
                 {"lora_dropout", o.dropout},
                 {"megatron_config", nullptr},
                 {"megatron_core", "megatron.core"},
                 {"modules_to_save", nullptr},
                 {"peft_type", "LORA"},
                 {"r", o.r},
                 {"rank_pattern", json::object()},
                 {"revision", nullptr},
                 {"target_modules", o.target_modules},
                 {"task_type", "CAUSAL_LM"},
                 {"use_dora", false},
                 {"use_rslora", o.use_rslora}};
  const std::string config_path = dir + "/adapter_config.json";
  {
    std::ofstream out(config_path + ".tmp");
    out << config.dump(2) << "\n";
    if (!out) return absl::InternalError(absl::StrCat("cannot write ", config_path));
  }
  std::filesystem::rename(config_path + ".tmp", config_path, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot rename into ", config_path, ": ", ec.message()));
  auto tensors = model.LoraTensors();
  for (auto& [name, t] : tensors) t = t.detach().to(torch::kCPU).contiguous();
  return WriteSafetensors(dir + "/adapter_model.safetensors", tensors, {{"format", "pt"}});
}

namespace {

// adapter_config.json fields PEFT may write as null (it does for base_model_name_or_path when the
// base has no name): absent or null gives the default, another type is an error naming the field.
template <typename T>
absl::StatusOr<T> OptionalField(const json& j, const char* field, T fallback, const std::string& path) {
  auto it = j.find(field);
  if (it == j.end() || it->is_null()) return fallback;
  const bool type_ok = std::is_same_v<T, bool>          ? it->is_boolean()
                       : std::is_same_v<T, std::string> ? it->is_string()
                                                        : it->is_number();
  if (!type_ok) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": field '", field, "' has the wrong type (", it->type_name(), ")"));
  }
  return it->get<T>();
}

}  // namespace

absl::StatusOr<AdapterConfig> ReadAdapterConfig(const std::string& dir) {
  const std::string path = dir + "/adapter_config.json";
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path));
  std::stringstream ss;
  ss << in.rdbuf();
  json j = json::parse(ss.str(), nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded() || !j.is_object()) return absl::InvalidArgumentError(absl::StrCat(path, ": not a JSON object"));
  auto field_error = [&](const char* field, const char* what) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": field '", field, "' ", what));
  };
  VIPER_ASSIGN_OR_RETURN(const std::string peft_type, OptionalField<std::string>(j, "peft_type", "", path));
  if (peft_type != "LORA") return field_error("peft_type", "must be \"LORA\"");
  AdapterConfig c;
  if (!j.contains("r") || !j["r"].is_number_integer() || j["r"].get<int>() < 1) return field_error("r", "must be a positive integer");
  c.lora.r = j["r"].get<int>();
  if (!j.contains("lora_alpha") || !j["lora_alpha"].is_number()) return field_error("lora_alpha", "must be a number");
  c.lora.alpha = j["lora_alpha"].get<double>();
  VIPER_ASSIGN_OR_RETURN(c.lora.dropout, OptionalField<double>(j, "lora_dropout", 0.0, path));
  VIPER_ASSIGN_OR_RETURN(c.lora.use_rslora, OptionalField<bool>(j, "use_rslora", false, path));
  VIPER_ASSIGN_OR_RETURN(const bool dora, OptionalField<bool>(j, "use_dora", false, path));
  if (dora) return absl::UnimplementedError(absl::StrCat(path, ": DoRA adapters are not supported"));
  VIPER_ASSIGN_OR_RETURN(const std::string bias, OptionalField<std::string>(j, "bias", "none", path));
  if (bias != "none") return absl::UnimplementedError(absl::StrCat(path, ": LoRA bias '", bias, "' is not supported"));
  VIPER_ASSIGN_OR_RETURN(const bool fan_in_fan_out, OptionalField<bool>(j, "fan_in_fan_out", false, path));
  if (fan_in_fan_out) return field_error("fan_in_fan_out", "must be false for Llama/Mistral");
  for (const char* pattern : {"rank_pattern", "alpha_pattern"}) {
    if (j.contains(pattern) && j[pattern].is_object() && !j[pattern].empty()) {
      return absl::UnimplementedError(absl::StrCat(path, ": ", pattern, " is not supported"));
    }
  }
  const json& tm = j.contains("target_modules") ? j["target_modules"] : json();
  c.lora.target_modules.clear();
  if (tm.is_array()) {
    for (const auto& m : tm) {
      if (!m.is_string()) return field_error("target_modules", "must list module names as strings");
      c.lora.target_modules.push_back(m.get<std::string>());
    }
  } else if (tm.is_string()) {
    return absl::UnimplementedError(absl::StrCat(path, ": target_modules as a regex is not supported"));
  } else {
    return field_error("target_modules", "must be a list of module names");
  }
  static const std::set<std::string> kKnown = {"q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj"};
  for (const auto& m : c.lora.target_modules) {
    if (!kKnown.count(m)) return field_error("target_modules", absl::StrCat("names unknown module '", m, "'").c_str());
  }
  VIPER_ASSIGN_OR_RETURN(c.base_model_name_or_path,
                         OptionalField<std::string>(j, "base_model_name_or_path", "", path));
  if (j.contains("task_type") && j["task_type"].is_string()) c.task_type = j["task_type"].get<std::string>();
  return c;
}

absl::Status LoadAdapter(LlamaModelImpl* model, const std::string& dir) {
  auto config = ReadAdapterConfig(dir);
  if (!config.ok()) return config.status();
  if (!model->has_lora()) {
    model->EnableLora(config->lora);
  } else if (model->lora_options().r != config->lora.r ||
             // PEFT writes target_modules from a set, in no fixed order.
             std::set<std::string>(model->lora_options().target_modules.begin(),
                                   model->lora_options().target_modules.end()) !=
                 std::set<std::string>(config->lora.target_modules.begin(),
                                       config->lora.target_modules.end())) {
    return absl::FailedPreconditionError(absl::StrCat(dir, ": adapter r/target_modules differ from the model's LoRA"));
  }
  const std::string path = dir + "/adapter_model.safetensors";
  auto file = SafetensorsFile::Open(path);
  if (!file.ok()) return file.status();
  std::set<std::string> expected;
  torch::NoGradGuard no_grad;
  for (auto& [name, t] : model->LoraTensors()) {
    expected.insert(name);
    if (!(*file)->Has(name)) return absl::InvalidArgumentError(absl::StrCat(path, ": missing tensor ", name));
    auto src = (*file)->Get(name);
    if (!src.ok()) return src.status();
    if (src->sizes() != t.sizes()) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": tensor ", name, " has shape [",
                                                     absl::StrJoin(src->sizes().vec(), ","), "], expected [",
                                                     absl::StrJoin(t.sizes().vec(), ","), "]"));
    }
    t.copy_(src->to(t.scalar_type()));
  }
  for (const auto& name : (*file)->names()) {
    if (!expected.count(name)) return absl::InvalidArgumentError(absl::StrCat(path, ": unexpected tensor ", name));
  }
  return absl::OkStatus();
}

}  // namespace viper::models
