#include "agent/policy.h"

#include <filesystem>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "agent/prompt.h"
#include "common/status_macros.h"
#include "common/validation.h"
#include "models/lm/peft_adapter.h"

namespace viper::agent {

namespace {

constexpr char kValueHeadFile[] = "value_head.safetensors";
constexpr char kValuePrefix[] = "value_head.";

std::string ShapeText(const torch::Tensor& t) { return absl::StrCat("[", absl::StrJoin(t.sizes().vec(), ","), "]"); }

}  // namespace

absl::StatusOr<std::unique_ptr<Policy>> Policy::Load(const std::string& base_dir, const std::string& adapter_dir,
                                                     const PolicyOptions& options) {
  namespace fs = std::filesystem;
  if (!IsFinitePositive(options.temperature)) {
    return absl::InvalidArgumentError(absl::StrCat("policy temperature must be a finite number > 0, got ",
                                                   options.temperature));
  }
  if (!fs::is_directory(base_dir)) {
    return absl::NotFoundError(absl::StrCat("policy base folder ", base_dir, " does not exist"));
  }
  std::unique_ptr<Policy> p(new Policy());
  p->base_dir_ = base_dir;
  for (const char* name : {"tokenizer.json", "tokenizer.model"}) {
    if (fs::exists(fs::path(base_dir) / name)) {
      p->tokenizer_file_ = (fs::path(base_dir) / name).string();
      break;
    }
  }
  if (p->tokenizer_file_.empty()) {
    return absl::NotFoundError(absl::StrCat(base_dir, " has neither tokenizer.json nor tokenizer.model"));
  }
  VIPER_ASSIGN_OR_RETURN(p->tokenizer_, models::LoadTokenizer(p->tokenizer_file_));
  VIPER_ASSIGN_OR_RETURN(p->model_, models::LlamaModelImpl::FromFolder(base_dir, options.device, options.dtype));
  if (p->tokenizer_->vocab_size() > p->model_->config().vocab_size) {
    return absl::InvalidArgumentError(absl::StrCat(p->tokenizer_file_, " has ", p->tokenizer_->vocab_size(),
                                                   " tokens but the model's vocab_size is ",
                                                   p->model_->config().vocab_size));
  }
  // SentencePiece marks word starts with "▁" and adds one before the first word itself.
  const std::vector<int32_t> probe = p->tokenizer_->Encode("go", /*add_special_tokens=*/false);
  p->leading_space_ = probe.empty() || !absl::StartsWith(p->tokenizer_->IdToToken(probe[0]), "\xE2\x96\x81");

  torch::manual_seed(options.seed);  // EnableLora draws A from torch's global generator
  p->value_head_ = models::ValueHead(p->model_->hidden_size(), options.value_head_width, options.seed);
  p->value_head_->to(options.device, options.dtype);
  if (!adapter_dir.empty()) {
    VIPER_RETURN_IF_ERROR(p->LoadAdapter(adapter_dir));
  } else {
    p->model_->EnableLora(options.lora);
  }
  p->scorer_ = std::make_unique<models::ActionScorer>(p->model_, p->value_head_, options.normalisation,
                                                     options.temperature);
  p->SetTraining(false);
  return p;
}

absl::StatusOr<models::ScoringRequest> Policy::Tokenise(const Decision& d) const {
  if (d.candidates.empty()) return absl::InvalidArgumentError("a decision has no candidate actions");
  models::ScoringRequest r;
  r.prompt = tokenizer_->Encode(BuildPrompt(d.goal, d.description, d.past_actions), /*add_special_tokens=*/true);
  for (const std::string& c : d.candidates) {
    r.candidates.push_back(tokenizer_->Encode(leading_space_ ? absl::StrCat(" ", c) : c, false));
    if (r.candidates.back().empty()) return absl::InvalidArgumentError(absl::StrCat("candidate \"", c, "\" has no tokens"));
  }
  return r;
}

absl::StatusOr<models::ScoringOutput> Policy::Score(const std::vector<Decision>& decisions) const {
  std::vector<models::ScoringRequest> batch;
  batch.reserve(decisions.size());
  for (const Decision& d : decisions) {
    VIPER_ASSIGN_OR_RETURN(auto r, Tokenise(d));
    batch.push_back(std::move(r));
  }
  return scorer_->Score(batch, models::ScoringMode::kTrie);
}

absl::Status Policy::SaveAdapter(const std::string& dir) const {
  VIPER_RETURN_IF_ERROR(models::SaveAdapter(*model_, dir, base_dir_));
  return value_head_->Save((std::filesystem::path(dir) / kValueHeadFile).string());
}

absl::Status Policy::LoadAdapter(const std::string& dir) {
  VIPER_RETURN_IF_ERROR(models::LoadAdapter(model_.get(), dir));
  const std::string vh = (std::filesystem::path(dir) / kValueHeadFile).string();
  if (std::filesystem::exists(vh)) VIPER_RETURN_IF_ERROR(value_head_->Load(vh));
  return absl::OkStatus();
}

absl::Status Policy::SaveBase(const std::string& dir) const {
  namespace fs = std::filesystem;
  VIPER_RETURN_IF_ERROR(model_->SaveFolder(dir));
  std::error_code ec;
  fs::copy_file(tokenizer_file_, fs::path(dir) / fs::path(tokenizer_file_).filename(),
                fs::copy_options::overwrite_existing, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot copy ", tokenizer_file_, " to ", dir, ": ", ec.message()));
  return absl::OkStatus();
}

std::vector<std::pair<std::string, torch::Tensor>> Policy::NamedTrainable() const {
  auto out = model_->LoraTensors();
  for (const auto& p : value_head_->named_parameters()) out.push_back({absl::StrCat(kValuePrefix, p.key()), p.value()});
  return out;
}

absl::Status Policy::AssignWeights(const std::vector<std::pair<std::string, torch::Tensor>>& tensors) {
  auto named = NamedTrainable();
  std::map<std::string, torch::Tensor> by_name(named.begin(), named.end());
  // Check everything first so a bad set changes nothing.
  for (const auto& [name, t] : tensors) {
    auto it = by_name.find(name);
    if (it == by_name.end()) return absl::InvalidArgumentError(absl::StrCat("weights: unknown tensor ", name));
    if (!t.sizes().equals(it->second.sizes())) {
      return absl::InvalidArgumentError(absl::StrCat("weights: tensor ", name, " has shape ", ShapeText(t),
                                                     ", the policy's is ", ShapeText(it->second)));
    }
  }
  torch::NoGradGuard no_grad;
  for (const auto& [name, t] : tensors) by_name[name].copy_(t);
  return absl::OkStatus();
}

std::vector<torch::Tensor> Policy::Parameters(bool include_base) const {
  std::vector<torch::Tensor> out;
  if (include_base) {
    for (const auto& p : model_->parameters()) out.push_back(p);
  } else {
    out = model_->TrainableParameters();
  }
  for (const auto& p : value_head_->parameters()) out.push_back(p);
  return out;
}

void Policy::SetBaseTrainable(bool trainable) {
  for (auto& p : model_->named_parameters()) {
    if (!absl::StrContains(p.key(), "lora_")) p.value().set_requires_grad(trainable);
  }
}

void Policy::SetTraining(bool training) {
  model_->train(training);
  value_head_->train(training);
}

absl::StatusOr<std::unique_ptr<Policy>> LoadPolicyCheckpoint(const std::string& dir, const std::string& base_override,
                                                             const PolicyOptions& options) {
  namespace fs = std::filesystem;
  if (!fs::exists(fs::path(dir) / "adapter_config.json")) {
    return absl::NotFoundError(absl::StrCat(dir, " is not a policy checkpoint (no adapter_config.json)"));
  }
  std::string base = base_override;
  if (base.empty()) {
    if (fs::exists(fs::path(dir) / "config.json")) {
      base = dir;
    } else {
      VIPER_ASSIGN_OR_RETURN(auto config, models::ReadAdapterConfig(dir));
      base = config.base_model_name_or_path;
    }
  }
  return Policy::Load(base, dir, options);
}

}  // namespace viper::agent
