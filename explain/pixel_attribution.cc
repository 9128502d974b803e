#include "explain/pixel_attribution.h"

#include "absl/strings/str_cat.h"
#include "captioner_service/florence/image_processor.h"
#include "common/status_macros.h"

namespace viper::explain {

namespace {

torch::Tensor Row(const std::vector<int64_t>& ids) {
  return torch::tensor(ids, torch::kInt64).unsqueeze(0);
}

cv::Mat HeatmapOf(const torch::Tensor& chw) {
  torch::Tensor h = chw.abs().sum(0).to(torch::kFloat32).contiguous();  // [H, W]
  cv::Mat m(static_cast<int>(h.size(0)), static_cast<int>(h.size(1)), CV_32FC1);
  std::memcpy(m.data, h.data_ptr<float>(), h.numel() * sizeof(float));
  return m;
}

// The encoder's inputs for one frame: normalised pixels [3, H, W] and the task prompt [1, P], on
// the model's device.
struct EncoderInputs {
  torch::Tensor pixels;
  torch::Tensor prompt;
};
absl::StatusOr<EncoderInputs> PrepareEncoderInputs(captioner_service::FlorenceCaptioner& captioner,
                                                   const captioner_service::Image& image,
                                                   const std::string& task) {
  VIPER_ASSIGN_OR_RETURN(std::vector<int32_t> prompt32, captioner.PromptIds(task));
  VIPER_ASSIGN_OR_RETURN(torch::Tensor pixels,
                         captioner_service::PreprocessImages({&image}, captioner.processor()));
  const torch::Device device = captioner.model().device();
  return EncoderInputs{pixels[0].to(device),
                       Row(std::vector<int64_t>(prompt32.begin(), prompt32.end())).to(device)};
}

}  // namespace

absl::StatusOr<CaptionTarget> MakeCaptionTarget(const captioner_service::FlorenceCaptioner& captioner,
                                                const std::string& caption) {
  const auto& tc = captioner.model().config().text;  // model() is non-const; config is read only
  CaptionTarget t;
  t.ids.push_back(tc.bos_token_id);
  for (int32_t id : captioner.tokenizer().Encode(caption, false)) t.ids.push_back(id);
  t.ids.push_back(tc.eos_token_id);
  t.word_spans = SplitWords(caption);
  VIPER_ASSIGN_OR_RETURN(std::vector<TokenRange> ranges,
                         TokenRangesOf(captioner.tokenizer(), caption, t.word_spans));
  for (TokenRange r : ranges) t.word_tokens.push_back({r.begin + 1, r.end + 1});
  return t;
}

absl::StatusOr<PixelAttribution> AttributeCaptionSpanToPixels(
    captioner_service::FlorenceCaptioner& captioner, const captioner_service::Image& image, const std::string& task,
    const std::string& caption, ByteSpan span, const models::IgOptions& options) {
  if (span.begin >= span.end || span.end > caption.size()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "span [", span.begin, ", ", span.end, ") is not inside the caption \"", caption, "\""));
  }
  VIPER_ASSIGN_OR_RETURN(CaptionTarget target, MakeCaptionTarget(captioner, caption));
  VIPER_ASSIGN_OR_RETURN(std::vector<TokenRange> ranges,
                         TokenRangesOf(captioner.tokenizer(), caption, {span}));
  if (ranges[0].end <= ranges[0].begin) {
    return absl::InvalidArgumentError(
        absl::StrCat("\"", caption.substr(span.begin, span.end - span.begin),
                     "\" has no tokens of its own in the caption"));
  }
  std::vector<float> mask(target.ids.size(), 0.f);
  for (int t = ranges[0].begin + 1; t < ranges[0].end + 1; ++t) mask[t] = 1.f;
  VIPER_ASSIGN_OR_RETURN(EncoderInputs in, PrepareEncoderInputs(captioner, image, task));
  models::Florence2ModelImpl* model = &captioner.model();
  const torch::Device device = model->device();
  const torch::Tensor prompt_t = in.prompt, target_t = Row(target.ids).to(device);
  const torch::Tensor mask_t = torch::tensor(mask).unsqueeze(0).to(torch::kBool).to(device);
  auto f = [model, prompt_t, target_t, mask_t](const torch::Tensor& batch) -> torch::Tensor {
    const int64_t S = batch.size(0);
    return model
        ->TeacherForcedLogProb(batch.to(model->dtype()), prompt_t.expand({S, -1}),
                               target_t.expand({S, -1}), {}, mask_t.expand({S, -1}))
        .to(torch::kFloat32);
  };
  const torch::Tensor x = in.pixels;
  PixelAttribution out;
  VIPER_ASSIGN_OR_RETURN(out.ig, models::IntegratedGradients(f, x, torch::zeros_like(x), options));
  out.heatmap = HeatmapOf(out.ig.attribution.cpu());
  return out;
}

absl::StatusOr<cv::Mat> ActionPixelGradient(captioner_service::FlorenceCaptioner& captioner,
                                            const captioner_service::Image& image, const std::string& task,
                                            const agent::Policy& policy,
                                            const agent::Decision& decision, int chosen) {
  VIPER_ASSIGN_OR_RETURN(DescriptionFunction fn, MakeDescriptionFunction(policy, decision, chosen));
  VIPER_ASSIGN_OR_RETURN(CaptionTarget target, MakeCaptionTarget(captioner, decision.description));
  if (target.word_spans.size() != fn.word_spans.size()) {
    return absl::InternalError("caption and description split into different words");
  }
  const int64_t W = target.word_spans.size(), U = target.ids.size();
  // One teacher-forced row per word, each summing only that word's tokens.
  std::vector<float> masks(W * U, 0.f);
  for (int64_t w = 0; w < W; ++w) {
    for (int t = target.word_tokens[w].begin; t < target.word_tokens[w].end; ++t)
      masks[w * U + t] = 1.f;
  }
  VIPER_ASSIGN_OR_RETURN(EncoderInputs in, PrepareEncoderInputs(captioner, image, task));
  models::Florence2ModelImpl* model = &captioner.model();
  const torch::Device device = model->device();
  const torch::Tensor prompt_t = in.prompt.expand({W, -1});
  const torch::Tensor target_t = Row(target.ids).to(device).expand({W, -1});
  const torch::Tensor mask_t = torch::tensor(masks).view({W, U}).to(torch::kBool).to(device);
  // Token -> word index of the policy's description tokens.
  const int64_t D = fn.embeddings.size(0);
  std::vector<int64_t> word_of_token(D, -1);
  for (int64_t w = 0; w < W; ++w) {
    for (int t = fn.word_tokens[w].begin; t < fn.word_tokens[w].end; ++t) word_of_token[t] = w;
  }
  const torch::Tensor embeddings = fn.embeddings;
  auto chain = [&](const torch::Tensor& batch) -> torch::Tensor {
    // batch [1, 3, h, w] -> word probabilities [W] -> scaled embeddings [1, D, H] -> log pi.
    torch::Tensor logp = model->TeacherForcedLogProb(
        batch.expand({W, -1, -1, -1}).to(model->dtype()), prompt_t, target_t, {}, mask_t);
    torch::Tensor word_p =
        torch::cat({logp.exp().to(torch::kFloat32), torch::ones({1})});  // index W: no word
    std::vector<int64_t> idx(word_of_token);
    for (auto& i : idx) i = i < 0 ? W : i;
    torch::Tensor scale =
        word_p.index_select(0, torch::tensor(idx, torch::kInt64)).unsqueeze(1);  // [D, 1]
    return fn.log_prob((embeddings * scale).unsqueeze(0));
  };
  VIPER_ASSIGN_OR_RETURN(torch::Tensor grad, models::InputGradient(chain, in.pixels));
  return HeatmapOf(grad.cpu());
}

}  // namespace viper::explain
