#include "captioner_service/florence/florence_captioner.h"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "captioner_service/florence/bicubic_resample.h"
#include "common/hash.h"
#include "models/generation/generation.h"

namespace viper::captioner_service {

const absl::flat_hash_map<std::string, std::string>& FlorenceTaskPrompts() {
  static const auto* const kPrompts = new absl::flat_hash_map<std::string, std::string>{
      {"<CAPTION>", "What does the image describe?"},
      {"<DETAILED_CAPTION>", "Describe in detail what is shown in the image."},
      {"<MORE_DETAILED_CAPTION>", "Describe with a paragraph what is shown in the image."},
  };
  return *kPrompts;
}

namespace {

// SHA-256 of the weights file(s), first 16 hex digits: two models of the same shape have the same
// file size, so the size alone let a caption cache outlive a retrained model. Files above 64 MiB
// (a real Florence-2 is 0.5-1.5 GB) hash their size and three 4 MiB samples, which differ between
// any two trainings, to keep loading fast.
absl::StatusOr<std::string> WeightsFingerprint(const std::string& folder) {
  namespace fs = std::filesystem;
  std::vector<fs::path> files;
  if (fs::exists(fs::path(folder) / "model.safetensors")) {
    files.push_back(fs::path(folder) / "model.safetensors");
  } else {
    for (const auto& e : fs::directory_iterator(folder)) {
      if (e.path().extension() == ".safetensors") files.push_back(e.path());
    }
    std::sort(files.begin(), files.end());
  }
  if (files.empty())
    return absl::NotFoundError(absl::StrCat("no .safetensors weights in ", folder));
  constexpr uint64_t kWhole = 64ull << 20, kSample = 4ull << 20;
  Sha256 hash;
  // Captions depend on the pixels the model sees too: a new resampler must not reuse cached
  // captions of the old (OpenCV's INTER_CUBIC until 2026-12-13).
  hash.Update("image processor: Pillow bicubic;");
  std::string buffer;
  for (const fs::path& f : files) {
    std::error_code ec;
    const uint64_t size = fs::file_size(f, ec);
    if (ec)
      return absl::NotFoundError(absl::StrCat("cannot stat ", f.string(), ": ", ec.message()));
    std::ifstream in(f, std::ios::binary);
    if (!in) return absl::NotFoundError(absl::StrCat("cannot read ", f.string()));
    hash.Update(absl::StrCat(f.filename().string(), ":", size, ";"));
    std::vector<std::pair<uint64_t, uint64_t>> ranges;  // (offset, length)
    if (size <= kWhole) {
      ranges.push_back({0, size});
    } else {
      ranges = {{0, kSample}, {size / 2 - kSample / 2, kSample}, {size - kSample, kSample}};
    }
    for (const auto& [offset, length] : ranges) {
      buffer.resize(length);
      in.seekg(static_cast<std::streamoff>(offset));
      in.read(buffer.data(), static_cast<std::streamsize>(length));
      if (!in) return absl::DataLossError(absl::StrCat("short read of ", f.string()));
      hash.Update(buffer);
    }
  }
  return hash.HexDigest().substr(0, 16);
}

}  // namespace

absl::StatusOr<std::unique_ptr<FlorenceCaptioner>> FlorenceCaptioner::Load(
    const std::string& folder, torch::Device device) {
  std::unique_ptr<FlorenceCaptioner> c(new FlorenceCaptioner());
  auto model = models::Florence2ModelImpl::FromFolder(folder, device, torch::kFloat32);
  if (!model.ok()) return model.status();
  c->model_ = *model;
  c->model_->eval();
  auto tok = models::LoadTokenizer(folder);
  if (!tok.ok()) return tok.status();
  c->tokenizer_ = std::move(*tok);
  auto proc = LoadImageProcessorConfig(folder);
  if (!proc.ok()) return proc.status();
  c->processor_ = *proc;
  c->device_ = device;
  // The model id names the folder and the weights' content, so caches never mix two models.
  auto fingerprint = WeightsFingerprint(folder);
  if (!fingerprint.ok()) return fingerprint.status();
  c->model_id_ = absl::StrCat(std::filesystem::path(folder).filename().string(), "@", *fingerprint);
  return c;
}

bool FlorenceCaptioner::SupportsTask(absl::string_view task) const {
  return FlorenceTaskPrompts().contains(std::string(task)) || (!task.empty() && task[0] != '<');
}

absl::StatusOr<std::vector<int32_t>> FlorenceCaptioner::PromptIds(absl::string_view task) const {
  auto it = FlorenceTaskPrompts().find(std::string(task));
  // A tag is rewritten to its prompt; free text (no tag) is used as the prompt itself.
  const std::string text = it != FlorenceTaskPrompts().end() ? it->second : std::string(task);
  if (!task.empty() && task[0] == '<' && it == FlorenceTaskPrompts().end()) {
    return absl::InvalidArgumentError(absl::StrCat("unknown task tag '", task, "'"));
  }
  auto ids = tokenizer_->Encode(text, /*add_special_tokens=*/true);
  if (ids.empty())
    return absl::InvalidArgumentError(absl::StrCat("task '", task, "' gives no prompt tokens"));
  return ids;
}

Image FlorenceCaptioner::PrepareForBatch(Image image) const {
  const int w = processor_.width, h = processor_.height;
  if ((image.width == w && image.height == h) || image.width <= 0 || image.height <= 0 ||
      image.rgb.size() != static_cast<size_t>(image.width) * image.height * 3) {
    return image;  // already the input size, or malformed: Caption reports it
  }
  const std::vector<uint8_t> resized = ResizeBicubicPil(
      reinterpret_cast<const uint8_t*>(image.rgb.data()), image.width, image.height, 3, w, h);
  Image out;
  out.width = w;
  out.height = h;
  out.rgb.assign(reinterpret_cast<const char*>(resized.data()), resized.size());
  return out;
}

absl::StatusOr<std::vector<std::string>> FlorenceCaptioner::Caption(
    const std::vector<const Image*>& images, const CaptionSettings& settings) {
  if (images.empty()) return std::vector<std::string>{};
  auto prompt = PromptIds(settings.task);
  if (!prompt.ok()) return prompt.status();
  auto pixels = PreprocessImages(images, processor_);
  if (!pixels.ok()) return pixels.status();
  torch::NoGradGuard no_grad;
  const int64_t B = images.size();
  std::vector<int64_t> ids64(prompt->begin(), prompt->end());
  auto text_ids = torch::tensor(ids64, torch::kInt64)
                      .unsqueeze(0)
                      .expand({B, static_cast<int64_t>(ids64.size())})
                      .contiguous();
  auto text_mask = torch::ones_like(text_ids, torch::kBool);
  auto enc = model_->Encode(pixels->to(device_), text_ids.to(device_), text_mask.to(device_));
  models::GenerationOptions g;
  g.max_new_tokens = settings.max_new_tokens;
  g.num_beams = settings.num_beams;
  g.repetition_penalty = settings.repetition_penalty;
  g.no_repeat_ngram_size = settings.no_repeat_ngram_size;
  const auto& tc = model_->config().text;
  g.decoder_start_token_id = tc.decoder_start_token_id;
  g.forced_bos_token_id = tc.forced_bos_token_id.value_or(-1);
  g.forced_eos_token_id = tc.forced_eos_token_id.value_or(-1);
  g.eos_token_id = tc.eos_token_id;
  g.pad_token_id = tc.pad_token_id;
  auto stepper = model_->MakeStepper(enc, settings.num_beams);
  auto generated = models::Generate(*stepper, B, g);
  if (!generated.ok()) return generated.status();
  std::vector<std::string> out;
  for (const auto& seq : *generated) {
    std::vector<int32_t> ids(seq.begin(), seq.end());
    out.push_back(std::string(
        absl::StripAsciiWhitespace(tokenizer_->Decode(ids, /*skip_special_tokens=*/true))));
  }
  return out;
}

}  // namespace viper::captioner_service
