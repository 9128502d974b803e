#include "captioner_service/training/captioner_trainer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <memory>
#include <set>

#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "captioner_service/training/caption_dataset.h"
#include "captioner_service/florence/florence_captioner.h"
#include "captioner_service/florence/image_processor.h"
#include "common/parallel_runner.h"
#include "common/random.h"
#include "common/status_macros.h"
#include "models/core/flat_parameters.h"
#include "models/florence2/florence2.h"
#include "models/tokenizers/tokenizer.h"
#include "models/tokenizers/wordlevel_builder.h"
#include "nlohmann/json.hpp"

namespace viper::captioner_service {

namespace {

constexpr int64_t kTextWidth = 128;  // d_model of the tiny BART and the projector's output

// Each DaViT stage's feature grid along one image side, as the patch-embedding convs (kernel 7 pad
// 3, then kernel 3 pad 1) produce it from `side` pixels (strides below 1 count as 1; validation
// refuses them).
std::vector<int> StageGrids(int side, const std::vector<int64_t>& strides) {
  std::vector<int> grids;
  int g = side;
  for (size_t s = 0; s < strides.size(); ++s) {
    const int kernel = s == 0 ? 7 : 3, pad = s == 0 ? 3 : 1;
    grids.push_back(g = (g + 2 * pad - kernel) / static_cast<int>(std::max<int64_t>(1, strides[s])) + 1);
  }
  return grids;
}

// A tiny Florence-2: the base's four-stage DaViT layout and BART encoder-decoder, small widths.
models::Florence2Config TinyCaptionerConfig(int64_t vocab_size, const CaptionerTrainOptions& o) {
  models::Florence2Config c = models::TinyFlorence2Config(vocab_size, kTextWidth, o.text_encoder_layers, o.text_heads,
                                                          /*ffn_dim=*/256, o.window_size);
  c.text.decoder_layers = o.text_decoder_layers;  // TinyFlorence2Config gives both sides the same depth
  const std::vector<int64_t>& dims = o.vision_dims;
  c.vision.embed_dim = dims;
  // Heads (and channel groups) of vision_head_dim channels, at most 4: with 16, {32, 32, 64, 128}
  // -> {2, 2, 4, 4}.
  c.vision.num_heads.clear();
  for (int64_t d : dims) c.vision.num_heads.push_back(std::clamp<int64_t>(d / o.vision_head_dim, 1, 4));
  c.vision.num_groups = c.vision.num_heads;
  c.vision.depths = o.vision_depths;
  c.vision.patch_stride = o.vision_strides;
  c.vision.mlp_ratio = o.vision_mlp_ratio;
  c.vision.projection_dim = kTextWidth;
  // Positions for the encoder's input (the image tokens and the prompt, ~10 words) and the
  // decoder's targets (~40 words at most): at least 128, more for finer image-token grids.
  const std::vector<int> rows = StageGrids(o.image_height, o.vision_strides);
  const std::vector<int> cols = StageGrids(o.image_width, o.vision_strides);
  const int64_t tokens = rows.empty() ? 1 : 1 + static_cast<int64_t>(rows.back()) * cols.back();
  c.text.max_position_embeddings = std::max<int64_t>(128, (tokens + 32 + 63) / 64 * 64);
  // WordLevel specials: <pad> 0, <s> 1, </s> 2, <unk> 3.
  c.text.pad_token_id = 0;
  c.text.bos_token_id = 1;
  c.text.eos_token_id = 2;
  c.text.decoder_start_token_id = 2;
  c.text.forced_bos_token_id = 1;
  c.text.forced_eos_token_id = 2;
  c.image_token_id = vocab_size;  // never embedded: image features are scattered, not looked up
  c.image_height = o.image_height;
  c.image_width = o.image_width;
  return c;
}

}  // namespace

std::vector<size_t> DecoderLengthRuns(const std::vector<size_t>& lengths, double pass_cost) {
  if (lengths.empty()) return {};
  const size_t n = lengths.size();
  for (size_t i = 1; i < n; ++i) TORCH_CHECK(lengths[i] <= lengths[i - 1], "DecoderLengthRuns: lengths not longest first");
  constexpr int kMaxRuns = 3;
  constexpr double kInf = 1e300;
  // best[k][i]: cost of the first i frames in k runs; from[k][i]: where the last of them starts.
  std::vector<std::vector<double>> best(kMaxRuns + 1, std::vector<double>(n + 1, kInf));
  std::vector<std::vector<size_t>> from(kMaxRuns + 1, std::vector<size_t>(n + 1, 0));
  best[0][0] = 0;
  for (int k = 1; k <= kMaxRuns; ++k) {
    for (size_t i = 1; i <= n; ++i) {
      for (size_t a = 0; a < i; ++a) {
        if (best[k - 1][a] >= kInf) continue;
        const double c = best[k - 1][a] + static_cast<double>(i - a) * lengths[a] + pass_cost;
        if (c < best[k][i]) best[k][i] = c, from[k][i] = a;
      }
    }
  }
  int runs = 1;
  for (int k = 2; k <= kMaxRuns; ++k) {
    if (best[k][n] < best[runs][n]) runs = k;
  }
  std::vector<size_t> starts(runs);
  for (size_t i = n, k = runs; k > 0; --k) i = starts[k - 1] = from[k][i];
  return starts;
}

namespace {

// The checks that need neither frames nor a vocabulary, made before minutes of frame collection.
absl::Status ValidateOptions(const CaptionerTrainOptions& o) {
  if (!(o.decay_fraction > 0 && o.decay_fraction <= 1)) {
    return absl::InvalidArgumentError(absl::StrCat("decay_fraction must be in (0, 1], got ", o.decay_fraction));
  }
  if (o.text_heads < 1 || kTextWidth % o.text_heads != 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("text_heads must divide the text width ", kTextWidth, ", got ", o.text_heads));
  }
  if (o.vision_head_dim < 1) {
    return absl::InvalidArgumentError(absl::StrCat("vision_head_dim must be >= 1, got ", o.vision_head_dim));
  }
  if (!(o.ema_decay >= 0 && o.ema_decay < 1)) {
    return absl::InvalidArgumentError(absl::StrCat("ema_decay must be in [0, 1), got ", o.ema_decay));
  }
  if (o.threads < 1) return absl::InvalidArgumentError(absl::StrCat("threads must be >= 1, got ", o.threads));
  if (o.image_width < 32 || o.image_height < 32 || o.image_width > 4096 || o.image_height > 4096) {
    return absl::InvalidArgumentError(
        absl::StrCat("image size must be 32 to 4096 a side, got ", o.image_width, "x", o.image_height));
  }
  // The architecture flags, checked by the config's own validation (the vocabulary size is not
  // known yet; any positive one checks the rest).
  return models::ValidateFlorence2Config(TinyCaptionerConfig(/*vocab_size=*/4, o), "captioner train");
}

// The vocabulary: every word of the descriptions and of the task prompts, sorted.
std::vector<std::string> Vocabulary(const std::vector<CaptionExample>& frames) {
  std::set<std::string> words;
  for (const auto& ex : frames) {
    for (absl::string_view w : absl::StrSplit(ex.description, ' ', absl::SkipEmpty())) words.insert(std::string(w));
  }
  for (const auto& [tag, prompt] : FlorenceTaskPrompts()) {
    for (absl::string_view w : absl::StrSplit(prompt, ' ', absl::SkipEmpty())) words.insert(std::string(w));
  }
  return std::vector<std::string>(words.begin(), words.end());
}

// Teacher forcing: each frame's target is [bos] words [eos], the decoder's input the same shifted
// right; both padded to the longest target.
struct CaptionTargets {
  std::vector<std::vector<int64_t>> tokens;  // per frame, unpadded
  size_t max_len = 0;
  torch::Tensor labels, dec_in, dec_mask;  // [frames, max_len]
};

absl::StatusOr<CaptionTargets> MakeCaptionTargets(const std::vector<CaptionExample>& frames,
                                                  const models::Tokenizer& tokenizer,
                                                  const models::Florence2TextConfig& tc) {
  CaptionTargets c;
  for (const auto& ex : frames) {
    std::vector<int64_t> t = {tc.bos_token_id};
    for (int32_t id : tokenizer.Encode(ex.description, /*add_special_tokens=*/false)) t.push_back(id);
    t.push_back(tc.eos_token_id);
    c.max_len = std::max(c.max_len, t.size());
    c.tokens.push_back(std::move(t));
  }
  if (static_cast<int64_t>(c.max_len) + 1 > tc.max_position_embeddings) {
    return absl::InternalError(absl::StrCat("descriptions of ", c.max_len, " tokens exceed the decoder's positions"));
  }
  const int64_t N = frames.size(), U = c.max_len;
  c.labels = torch::full({N, U}, tc.pad_token_id, torch::kInt64);
  c.dec_in = torch::full({N, U}, tc.pad_token_id, torch::kInt64);
  for (int64_t i = 0; i < N; ++i) {
    const auto& t = c.tokens[i];
    for (size_t j = 0; j < t.size(); ++j) {
      c.labels[i][j] = t[j];
      c.dec_in[i][j] = j == 0 ? tc.decoder_start_token_id : t[j - 1];
    }
  }
  c.dec_mask = c.dec_in.ne(tc.pad_token_id);
  c.dec_mask.select(1, 0).fill_(true);
  return c;
}

// Dense presence targets over every entity type seen (objects, receptacles, lamps): for the image
// tokens [N, 1 + g*g, K] (token 0, the spatial mean, is "anywhere in the frame", token 1 + i*g + j
// grid cell (i, j)), and for the raw features of stages first_stage..2 [N, g_s², K]. Localised
// labels teach the tower shapes far faster than the caption loss alone. The targets are uint8, to
// keep the finer grids small; they are converted per batch.
class PresenceLabeller {
 public:
  // `fo` gives the finest supervised grid (region_rows x region_cols) and the render size.
  PresenceLabeller(const std::vector<CaptionExample>& frames, const FrameCollectionOptions& fo)
      : frames_(frames), fine_rows_(fo.region_rows), fine_cols_(fo.region_cols), image_size_(fo.image_size) {
    for (const auto& ex : frames_) {
      for (const auto& t : ex.visible_objects) type_index_.emplace(t, 0);
      for (const auto& r : ex.regions) type_index_.emplace(r.type, 0);
    }
    int64_t k = 0;
    for (auto& [name, i] : type_index_) i = k++;
    types_ = std::max<int64_t>(1, k);
  }

  int64_t types() const { return types_; }

  // [N, 1, K]: the types anywhere in each frame.
  torch::Tensor Frame() const {
    const int64_t N = frames_.size();
    auto global = torch::zeros({N, 1, types_}, torch::kUInt8);
    for (int64_t i = 0; i < N; ++i) {
      for (const auto& t : frames_[i].visible_objects) global[i][0][type_index_.at(t)] = 1;
      for (const auto& r : frames_[i].regions) {
        if (*std::max_element(r.cell_pixels.begin(), r.cell_pixels.end()) > 0) global[i][0][type_index_.at(r.type)] = 1;
      }
    }
    return global;
  }

  // [N, gr * gc, K]: the types in each cell of a gr x gc grid, pooled from the finest grid.
  torch::Tensor Cells(int gr, int gc) const {
    const int64_t N = frames_.size();
    const int cells = gr * gc;
    auto t = torch::zeros({N, cells, types_}, torch::kUInt8);
    auto acc = t.accessor<uint8_t, 3>();
    // Fine cells per cell, down and across: a stage's grid is the finer one's over the strides
    // between them, which divide it exactly (checked before the frames are collected).
    const int fr = fine_rows_ / gr, fc = fine_cols_ / gc;
    const double cell_area = (image_size_ / static_cast<double>(gr)) * (image_size_ / static_cast<double>(gc));
    std::vector<int32_t> counts(cells);
    for (int64_t i = 0; i < N; ++i) {
      for (const auto& r : frames_[i].regions) {
        std::fill(counts.begin(), counts.end(), 0);
        for (int y = 0; y < fine_rows_; ++y) {
          for (int x = 0; x < fine_cols_; ++x) counts[(y / fr) * gc + x / fc] += r.cell_pixels[y * fine_cols_ + x];
        }
        const int32_t most = *std::max_element(counts.begin(), counts.end());
        // A cell holds the type when it covers 1% of the cell, or is where most of a tiny one is.
        for (int c = 0; c < cells; ++c) {
          if (counts[c] > 0 && (counts[c] >= 0.01 * cell_area || counts[c] == most)) {
            acc[i][c][type_index_.at(r.type)] = 1;
          }
        }
      }
    }
    return t;
  }

 private:
  const std::vector<CaptionExample>& frames_;
  const int fine_rows_, fine_cols_, image_size_;
  std::map<std::string, int64_t> type_index_;  // entity type -> its index along K
  int64_t types_ = 1;                          // K
};

// One shard's summed loss, normalised by the whole batch's token and frame counts so that the
// shards' losses (and gradients) add up to the batch's.
struct ShardResult {
  double caption = 0, aux = 0;
  std::vector<torch::Tensor> grads;  // per entry of the trainable parameters; undefined: unused
};

// The state of one training run, built up in the order TrainTinyCaptioner calls its steps.
class CaptionerTraining {
 public:
  explicit CaptionerTraining(const CaptionerTrainOptions& o) : o_(o), t0_(std::chrono::steady_clock::now()) {}

  // Data: the frames (at the model's input size, with region counts on the finest supervised
  // grid) and the tokenizer of their words, written to the output folder.
  absl::Status CollectData();
  // Model: a randomly initialised tiny Florence-2 in training mode, and the shards' threads.
  void CreateModel();
  // Targets: caption tokens, presence targets and their heads (seeded), and the task prompt.
  absl::Status BuildTargets();
  // Optimiser: the trainable parameters, split into the text and the vision side.
  void CollectParameters();
  // Steps: until the time budget or max_steps runs out.
  absl::Status Train();
  // The (averaged) weights, the processor config and training_info.json, into out_dir.
  absl::Status Save();

 private:
  void Say(const std::string& s) const {
    if (o_.progress) o_.progress(s);
  }
  double Elapsed() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count();
  }
  absl::Status ChooseGrids();
  absl::Status CheckFrameSizes() const;
  void BuildPresenceTargetsAndHeads();
  absl::Status Step(Rng& rng);
  std::vector<std::vector<int64_t>> SampleShards(Rng& rng, double* batch_tokens) const;
  ShardResult RunShard(int shard, const std::vector<int64_t>& idx, double batch_tokens);
  torch::Tensor CaptionLoss(const std::vector<int64_t>& idx, const torch::Tensor& index,
                            const models::Florence2ModelImpl::EncoderOutput& enc);
  torch::Tensor PresenceLoss(const torch::Tensor& index, const torch::Tensor& image_tokens,
                             const std::vector<models::DaViTFeatures>& stages);
  void FlattenShard(int sh, const ShardResult& r);
  absl::Status CreateOptimiser(const std::vector<ShardResult>& results);
  double Update();
  double LearningRate() const;
  void Report(const std::vector<ShardResult>& results, double lr);

  const CaptionerTrainOptions& o_;
  const std::chrono::steady_clock::time_point t0_;

  // Data.
  FrameCollectionOptions fo_;
  std::vector<int> stage_rows_, stage_cols_;  // each DaViT stage's feature grid
  int first_stage_ = 3;                       // the first stage whose raw features get presence targets
  std::vector<CaptionExample> frames_;
  std::unique_ptr<models::Tokenizer> tokenizer_;

  // Model.
  ImageProcessorConfig proc_;
  models::Florence2Config config_;
  std::shared_ptr<models::Florence2ModelImpl> model_;
  int shards_ = 1;
  std::unique_ptr<ParallelRunner> runner_;  // the worker threads of the data-parallel steps

  // Targets.
  CaptionTargets captions_;
  torch::Tensor presence_;                     // of the image tokens
  std::vector<torch::Tensor> stage_presence_;  // of stages first_stage..2
  std::vector<torch::nn::Linear> stage_heads_;
  torch::nn::Linear aux_head_{nullptr};  // over the image tokens
  torch::Tensor prompt_;                 // [1, prompt length]

  // Optimiser. Two groups, the text model and the vision side (tower, projector, presence heads),
  // which may take a larger learning rate. Each is one flat buffer (see FlatParameters), made
  // after the first step, when the parameters that get no gradient are known: they are left out,
  // as AdamW skipped them before.
  std::vector<torch::Tensor> params_;
  std::vector<bool> is_vision_;  // per entry of params_
  std::vector<std::vector<size_t>> group_members_ = std::vector<std::vector<size_t>>(2);  // [group]: into params_
  std::vector<std::unique_ptr<models::FlatParameters>> flat_groups_;
  // [group][shard]: each shard's gradients laid out like its group's buffer, reused every step.
  std::vector<std::vector<torch::Tensor>> shard_grads_;
  std::vector<size_t> left_out_;  // indices into params_ without a slot (no gradient at step 0)
  std::unique_ptr<torch::optim::AdamW> opt_;
  std::vector<torch::Tensor> averaged_;  // [group]: the moving average of its buffer (ema_decay > 0)

  // Steps.
  std::vector<torch::Tensor> shard_pixels_;  // [batch_size, 3, height, width] per shard
  double budget_s_ = 0, train_start_ = 0;
  int step_ = 0;
  double ema_ = 0, aux_ema_ = 0, grad_norm_ema_ = 0;
  int clipped_steps_ = 0;  // steps whose gradient norm exceeded the clip (1.0)
  // Seconds: shard 0's pixels and vision forward, its forward+backward, the optimiser update, the whole step.
  double t_vision_ = 0, t_shard_ = 0, t_update_ = 0, t_step_ = 0;
};

absl::Status CaptionerTraining::CollectData() {
  fo_.split = env::Split::kTrain;
  fo_.max_games = o_.max_games;
  fo_.seed = env::kDefaultGenerationSeed;
  fo_.threads = o_.threads;
  // Frames are kept at the model's input size (what the image processor would resize them to), so
  // that many fit in memory; the number of games bounds them.
  fo_.stored_width = o_.image_width;
  fo_.stored_height = o_.image_height;
  fo_.max_frames = std::numeric_limits<size_t>::max();
  VIPER_RETURN_IF_ERROR(ChooseGrids());
  auto frames = CollectFrames(fo_);
  if (!frames.ok()) return frames.status();
  frames_ = std::move(*frames);
  Say(absl::StrFormat("captioner: %d distinct training frames from %d train games (%.0f s)", frames_.size(),
                      o_.max_games, Elapsed()));
  const std::string tok_path = o_.out_dir + "/tokenizer.json";
  VIPER_RETURN_IF_ERROR(models::WriteWordLevelTokenizerJson(tok_path, Vocabulary(frames_)));
  auto tokenizer = models::LoadTokenizer(tok_path);
  if (!tokenizer.ok()) return tokenizer.status();
  tokenizer_ = std::move(*tokenizer);
  return absl::OkStatus();
}

// Each stage's feature grid; regions are counted on the finest grid that is supervised, and each
// later stage's grid must divide it, so that its targets can be pooled from it.
absl::Status CaptionerTraining::ChooseGrids() {
  if (o_.vision_strides.size() != 4) return absl::InvalidArgumentError("vision_strides: four strides expected");
  for (int64_t stride : o_.vision_strides) {
    if (stride < 1) return absl::InvalidArgumentError("vision_strides must be >= 1");
  }
  stage_rows_ = StageGrids(o_.image_height, o_.vision_strides);
  stage_cols_ = StageGrids(o_.image_width, o_.vision_strides);
  first_stage_ = std::clamp(o_.aux_first_stage, 1, 3);
  fo_.region_rows = stage_rows_[first_stage_];
  fo_.region_cols = stage_cols_[first_stage_];
  for (int st = first_stage_ + 1; st < 4; ++st) {
    if (fo_.region_rows % stage_rows_[st] != 0 || fo_.region_cols % stage_cols_[st] != 0) {
      return absl::InvalidArgumentError(absl::StrFormat(
          "image size %dx%d: DaViT stage %d's %dx%d grid does not divide stage %d's %dx%d, so the presence "
          "targets cannot be pooled; choose sides that the strides divide, or a later aux_first_stage",
          o_.image_width, o_.image_height, st, stage_cols_[st], stage_rows_[st], first_stage_, fo_.region_cols,
          fo_.region_rows));
    }
  }
  return absl::OkStatus();
}

void CaptionerTraining::CreateModel() {
  proc_.height = o_.image_height;
  proc_.width = o_.image_width;
  config_ = TinyCaptionerConfig(tokenizer_->vocab_size(), o_);
  model_ = models::Florence2ModelImpl::Random(config_, o_.seed);
  model_->SetTrainable(true);
  model_->train();
  shards_ = std::clamp(o_.threads, 1, o_.batch_size);
  runner_ = std::make_unique<ParallelRunner>(shards_, [] { torch::set_num_threads(1); });
}

absl::Status CaptionerTraining::BuildTargets() {
  VIPER_RETURN_IF_ERROR(CheckFrameSizes());
  Say(absl::StrFormat("captioner: %d frames kept as RGB8 at %dx%d (%.0f MB)", static_cast<int>(frames_.size()),
                      proc_.width, proc_.height, frames_.size() * 3.0 * proc_.width * proc_.height / 1e6));
  auto captions = MakeCaptionTargets(frames_, *tokenizer_, config_.text);
  if (!captions.ok()) return captions.status();
  captions_ = std::move(*captions);
  BuildPresenceTargetsAndHeads();
  std::vector<int64_t> prompt;
  for (int32_t id : tokenizer_->Encode(FlorenceTaskPrompts().at("<DETAILED_CAPTION>"), true)) prompt.push_back(id);
  prompt_ = torch::tensor(prompt, torch::kInt64).unsqueeze(0);
  return absl::OkStatus();
}

// The frames stay RGB8 at the input size (a quarter of float32's memory); each shard normalises
// its own frames with the image processor's code, so training sees what captioning sees (the
// losses are the same to the last digit as with all frames normalised up front). That took ~5 s
// at 96 px (~18 s at 144), and the process peaked at 3.76 GB against 1.23 GB now.
absl::Status CaptionerTraining::CheckFrameSizes() const {
  for (size_t i = 0; i < frames_.size(); ++i) {
    const Image& img = frames_[i].image;
    if (img.width != proc_.width || img.height != proc_.height ||
        img.rgb.size() != static_cast<size_t>(proc_.width) * proc_.height * 3) {
      return absl::InternalError(absl::StrCat("frame ", i, " is ", img.width, "x", img.height, ", not the input size ",
                                              proc_.width, "x", proc_.height));
    }
  }
  return absl::OkStatus();
}

// The presence targets, then the heads that predict them (used only while training, not saved).
void CaptionerTraining::BuildPresenceTargetsAndHeads() {
  const PresenceLabeller labeller(frames_, fo_);
  const int64_t k = labeller.types();
  const torch::Tensor global = labeller.Frame();
  presence_ = torch::cat({global, labeller.Cells(stage_rows_[3], stage_cols_[3])}, 1);
  torch::manual_seed(o_.seed);  // the presence heads' initialisation, so a run repeats
  for (int st = first_stage_; st < 3; ++st) {
    stage_presence_.push_back(labeller.Cells(stage_rows_[st], stage_cols_[st]));
    stage_heads_.emplace_back(torch::nn::LinearOptions(config_.vision.embed_dim[st], k));
  }
  {
    const int64_t N = frames_.size();
    double len_sum = 0;
    for (const auto& t : captions_.tokens) len_sum += t.size();
    // The presence loss of the best image-blind predictor (per-type frequencies), for comparison.
    auto f = presence_.to(torch::kFloat32).mean(0).clamp(1e-6, 1 - 1e-6);  // per token and type
    const double prior_bce = -(f * f.log() + (1 - f) * (1 - f).log()).sum(1).mean().item<double>();
    Say(absl::StrFormat("captioner: %d entity types on a %dx%d grid, targets %.1f tokens on average (max %d), "
                        "image-blind presence loss %.3f",
                        k, stage_cols_[3], stage_rows_[3], len_sum / N, captions_.max_len, prior_bce));
  }
  aux_head_ = torch::nn::Linear(torch::nn::LinearOptions(config_.text.d_model, presence_.size(2)));
}

// Two groups: the text model, and the vision side (tower, projector, presence heads), which may
// take a larger learning rate.
void CaptionerTraining::CollectParameters() {
  std::set<const void*> vision_set, listed;
  for (const auto& [name, t] : model_->NamedTensors()) {
    if (name.find("vision_tower") != std::string::npos || name.find("multi_modal_projector") != std::string::npos) {
      vision_set.insert(t.unsafeGetTensorImpl());
    }
  }
  for (auto& p : model_->parameters()) {
    if (!p.requires_grad() || !listed.insert(p.unsafeGetTensorImpl()).second) continue;  // tied: once
    params_.push_back(p);
    is_vision_.push_back(vision_set.count(p.unsafeGetTensorImpl()) > 0);
  }
  if (o_.aux_weight > 0) {
    std::vector<torch::Tensor> head_params = aux_head_->parameters();
    for (auto& h : stage_heads_) for (auto& p : h->parameters()) head_params.push_back(p);
    for (auto& p : head_params) {
      params_.push_back(p);
      is_vision_.push_back(true);
    }
  }
  int64_t side[2] = {0, 0};  // text, vision
  for (size_t p = 0; p < params_.size(); ++p) side[is_vision_[p] ? 1 : 0] += params_[p].numel();
  Say(absl::StrFormat("captioner: %d text and %d vision-side parameters", side[0], side[1]));
}

absl::Status CaptionerTraining::Train() {
  Rng rng(o_.seed);  // draws the batches
  // minutes 0: no time budget, the step count alone decides (the same training on any machine).
  budget_s_ = o_.minutes > 0 ? o_.minutes * 60.0 : std::numeric_limits<double>::infinity();
  train_start_ = Elapsed();
  for (int sh = 0; sh < shards_; ++sh) {
    shard_pixels_.push_back(torch::empty({o_.batch_size, 3, proc_.height, proc_.width}));
  }
  for (; step_ < o_.max_steps && Elapsed() - train_start_ < budget_s_; ++step_) {
    VIPER_RETURN_IF_ERROR(Step(rng));
  }
  return absl::OkStatus();
}

// One optimisation step: a batch drawn and split into shards, each shard's loss and gradients on
// its own thread, then the update.
absl::Status CaptionerTraining::Step(Rng& rng) {
  const double t_begin = Elapsed();
  double batch_tokens = 0;
  const std::vector<std::vector<int64_t>> shard_idx = SampleShards(rng, &batch_tokens);
  std::vector<ShardResult> results(shards_);
  const absl::Status ran = runner_->Run([&](int sh) {
    results[sh] = RunShard(sh, shard_idx[sh], batch_tokens);
    if (!flat_groups_.empty()) FlattenShard(sh, results[sh]);  // from step 1 on, in parallel
  });
  if (!ran.ok()) return absl::InternalError(absl::StrCat("captioner training step ", step_, ": ", ran.message()));
  const double t_update_start = Elapsed();
  if (!opt_) {
    VIPER_RETURN_IF_ERROR(CreateOptimiser(results));
  }
  const double lr = Update();
  t_update_ += Elapsed() - t_update_start;
  t_step_ += Elapsed() - t_begin;
  Report(results, lr);
  return absl::OkStatus();
}

// The batch (frames drawn uniformly, with replacement) split into the shards; adds its target
// tokens to *batch_tokens.
std::vector<std::vector<int64_t>> CaptionerTraining::SampleShards(Rng& rng, double* batch_tokens) const {
  const std::vector<std::vector<int64_t>>& targets = captions_.tokens;
  const int64_t N = frames_.size();
  std::vector<int64_t> idx;
  for (int b = 0; b < o_.batch_size; ++b) idx.push_back(static_cast<int64_t>(rng.Uniform(N)));
  for (int64_t i : idx) *batch_tokens += targets[i].size();
  // Data parallelism over the cores, one intra-op thread each, since libtorch's own threading
  // gained only 1.24x on two cores (most ops are too small to split). Each shard decodes up to
  // its longest target, so shards of similar cost are built longest target first: a frame goes
  // to the shard whose cost, frames x (kFrameCost + longest target), grows least.
  constexpr double kFrameCost = 100;  // vision + encoder per frame, in decoder-token units (FLOPs)
  std::sort(idx.begin(), idx.end(), [&](int64_t a, int64_t b) {
    return targets[a].size() != targets[b].size() ? targets[a].size() > targets[b].size() : a < b;
  });
  std::vector<std::vector<int64_t>> shard_idx(shards_);
  for (int64_t i : idx) {
    int best = 0;
    double best_cost = 0;
    for (int sh = 0; sh < shards_; ++sh) {
      const auto& s = shard_idx[sh];
      const double longest = static_cast<double>(s.empty() ? targets[i].size() : targets[s.front()].size());
      const double cost = (s.size() + 1) * (kFrameCost + longest);
      if (sh == 0 || cost < best_cost) best = sh, best_cost = cost;
    }
    shard_idx[best].push_back(i);
  }
  return shard_idx;
}

// One shard's forward and backward pass (on its worker thread).
ShardResult CaptionerTraining::RunShard(int shard, const std::vector<int64_t>& idx, double batch_tokens) {
  const bool timed = shard == 0;
  ShardResult r;
  const double t_start = Elapsed();
  // idx comes longest target first (the shards are built in that order), as the decoder runs
  // (CaptionLoss) need (DecoderLengthRuns checks it).
  const int64_t n = static_cast<int64_t>(idx.size());
  auto index = torch::tensor(idx, torch::kInt64);
  std::vector<models::DaViTFeatures> stages;
  std::vector<const Image*> images;
  for (int64_t i : idx) images.push_back(&frames_[i].image);
  // The shard's buffer, reused every step (its graph is gone once the gradients are computed).
  torch::Tensor pixels = shard_pixels_[shard].narrow(0, 0, n);
  const absl::Status preprocessed = PreprocessImagesInto(images, proc_, pixels);
  TORCH_CHECK(preprocessed.ok(), "preprocessing a batch: ", preprocessed.ToString());  // sizes: CheckFrameSizes
  auto image_tokens = model_->EncodeImage(pixels, &stages);
  if (timed) t_vision_ += Elapsed() - t_start;
  auto enc = model_->EncodeWithImageTokens(image_tokens, prompt_.expand({n, prompt_.size(1)}));
  const torch::Tensor caption_loss = CaptionLoss(idx, index, enc) / batch_tokens;
  torch::Tensor loss = caption_loss;
  if (o_.aux_weight > 0) {
    auto aux = PresenceLoss(index, image_tokens, stages);
    r.aux = aux.item<double>();
    loss = loss + o_.aux_weight * aux;
  }
  r.caption = caption_loss.item<double>();
  r.grads = torch::autograd::grad({loss}, params_, /*grad_outputs=*/{}, /*retain_graph=*/false,
                                  /*create_graph=*/false, /*allow_unused=*/true);
  if (timed) t_shard_ += Elapsed() - t_start;
  return r;
}

// The shard's caption cross-entropy, summed over its target tokens. The decoder runs over
// consecutive runs of frames, each only as long as its longest target (the same loss as one
// padded pass: padding is masked). A pass costs about as much as 48 target tokens of padding.
torch::Tensor CaptionerTraining::CaptionLoss(const std::vector<int64_t>& idx, const torch::Tensor& index,
                                             const models::Florence2ModelImpl::EncoderOutput& enc) {
  const int64_t n = static_cast<int64_t>(idx.size());
  std::vector<size_t> lengths;
  for (int64_t i : idx) lengths.push_back(captions_.tokens[i].size());
  const std::vector<size_t> starts = DecoderLengthRuns(lengths, /*pass_cost=*/48);
  torch::Tensor caption_loss;
  for (size_t g = 0; g < starts.size(); ++g) {
    const int64_t a = static_cast<int64_t>(starts[g]);
    const int64_t rows = (g + 1 < starts.size() ? static_cast<int64_t>(starts[g + 1]) : n) - a;
    const int64_t ub = static_cast<int64_t>(lengths[a]);
    auto run = index.narrow(0, a, rows);
    models::Florence2ModelImpl::EncoderOutput part{enc.hidden.narrow(0, a, rows), enc.mask.narrow(0, a, rows)};
    auto logits = model_->DecodeLogits(captions_.dec_in.index_select(0, run).narrow(1, 0, ub),
                                       captions_.dec_mask.index_select(0, run).narrow(1, 0, ub), part);
    auto lab = captions_.labels.index_select(0, run).narrow(1, 0, ub);
    auto ce = torch::nn::functional::cross_entropy(logits.reshape({-1, logits.size(-1)}), lab.reshape({-1}),
                                                   torch::nn::functional::CrossEntropyFuncOptions()
                                                       .ignore_index(config_.text.pad_token_id)
                                                       .reduction(torch::kSum));
    caption_loss = caption_loss.defined() ? caption_loss + ce : ce;
  }
  return caption_loss;
}

// The shard's presence loss: summed over types, averaged over tokens and frames (a mean over ~90
// types would scale the signal down ~90x); each supervised stage counts alike.
torch::Tensor CaptionerTraining::PresenceLoss(const torch::Tensor& index, const torch::Tensor& image_tokens,
                                              const std::vector<models::DaViTFeatures>& stages) {
  TORCH_CHECK(image_tokens.size(1) == presence_.size(1), "image tokens ", image_tokens.sizes(),
              " do not match the presence grid ", presence_.sizes());
  auto bce = [&](const torch::Tensor& logits, const torch::Tensor& targets) {
    return torch::nn::functional::binary_cross_entropy_with_logits(
               logits, targets.index_select(0, index).to(torch::kFloat32),
               torch::nn::functional::BinaryCrossEntropyWithLogitsFuncOptions().reduction(torch::kSum)) /
           static_cast<double>(o_.batch_size * targets.size(1));
  };
  auto aux = bce(aux_head_(image_tokens), presence_);
  for (size_t h = 0; h < stage_heads_.size(); ++h) {
    aux = aux + bce(stage_heads_[h](stages[first_stage_ + h].tokens), stage_presence_[h]);
  }
  return aux;
}

// Lays the shard's gradients out like the flat buffers, in its slot of shard_grads_.
void CaptionerTraining::FlattenShard(int sh, const ShardResult& r) {
  for (size_t g = 0; g < flat_groups_.size(); ++g) {
    std::vector<torch::Tensor> grads;
    for (size_t p : group_members_[g]) grads.push_back(r.grads[p]);
    flat_groups_[g]->FlattenInto(grads, shard_grads_[g][sh]);
  }
  // If one of them got a gradient later, it would be ignored.
  for (size_t p : left_out_) {
    TORCH_CHECK(!r.grads[p].defined(), "parameter ", p,
                " got a gradient after an unused first step: it has no optimiser slot");
  }
}

// After the first step: the groups of the parameters that got a gradient, their flat buffers and
// gradient slots, and AdamW over the buffers; then the first step's gradients are flattened.
absl::Status CaptionerTraining::CreateOptimiser(const std::vector<ShardResult>& results) {
  for (size_t p = 0; p < params_.size(); ++p) {
    bool used = false;
    for (const ShardResult& r : results) used = used || r.grads[p].defined();
    (used ? group_members_[is_vision_[p] ? 1 : 0] : left_out_).push_back(p);
  }
  std::vector<torch::optim::OptimizerParamGroup> groups;
  for (const auto& members : group_members_) {
    if (members.empty()) return absl::InternalError("captioner training: an optimiser group got no gradient");
    std::vector<torch::Tensor> group_params;
    for (size_t p : members) group_params.push_back(params_[p]);
    flat_groups_.push_back(std::make_unique<models::FlatParameters>(group_params));
    shard_grads_.emplace_back();
    for (int sh = 0; sh < shards_; ++sh) shard_grads_.back().push_back(torch::empty({flat_groups_.back()->numel()}));
    groups.emplace_back(std::vector<torch::Tensor>{flat_groups_.back()->buffer()},
                        std::make_unique<torch::optim::AdamWOptions>(
                            torch::optim::AdamWOptions(o_.learning_rate).weight_decay(0.01)));
  }
  opt_ = std::make_unique<torch::optim::AdamW>(std::move(groups),
                                               torch::optim::AdamWOptions(o_.learning_rate).weight_decay(0.01));
  const absl::Status flattened = runner_->Run([&](int sh) { FlattenShard(sh, results[sh]); });
  if (!flattened.ok()) return absl::InternalError(absl::StrCat("captioner training step 0: ", flattened.message()));
  return absl::OkStatus();
}

// Sums the shards' gradients, clips them, steps the optimiser and the moving average; returns
// the step's learning rate.
double CaptionerTraining::Update() {
  // Gradients summed in shard order, so a run is reproducible for a given shard count.
  std::vector<torch::Tensor> buffers;
  for (size_t g = 0; g < flat_groups_.size(); ++g) {
    torch::Tensor& sum = shard_grads_[g][0];
    for (int sh = 1; sh < shards_; ++sh) sum.add_(shard_grads_[g][sh]);
    flat_groups_[g]->buffer().mutable_grad() = sum;
    buffers.push_back(flat_groups_[g]->buffer());
  }
  const double lr = LearningRate();
  static_cast<torch::optim::AdamWOptions&>(opt_->param_groups()[0].options()).lr(lr);
  static_cast<torch::optim::AdamWOptions&>(opt_->param_groups()[1].options()).lr(lr * o_.vision_lr_scale);
  const double grad_norm = torch::nn::utils::clip_grad_norm_(buffers, 1.0);
  grad_norm_ema_ = step_ == 0 ? grad_norm : 0.95 * grad_norm_ema_ + 0.05 * grad_norm;
  clipped_steps_ += grad_norm > 1.0;
  opt_->step();
  if (o_.ema_decay > 0) {
    torch::NoGradGuard no_grad;
    for (size_t g = 0; g < flat_groups_.size(); ++g) {
      const torch::Tensor& trained = flat_groups_[g]->buffer();
      if (averaged_.size() <= g) averaged_.push_back(trained.detach().clone());
      else averaged_[g].mul_(o_.ema_decay).add_(trained.detach(), 1 - o_.ema_decay);
    }
  }
  return lr;
}

// Linear warm-up, constant, then cosine decay over the last decay_fraction of the budget.
double CaptionerTraining::LearningRate() const {
  const double frac = std::min(1.0, std::max((Elapsed() - train_start_) / budget_s_,
                                             static_cast<double>(step_) / o_.max_steps));
  const double hold = 1.0 - o_.decay_fraction;
  const double decay = frac < hold ? 1.0 : 0.5 * (1 + std::cos(M_PI * (frac - hold) / o_.decay_fraction));
  return o_.learning_rate * std::min(1.0, (step_ + 1) / 50.0) * decay;
}

// The losses' moving averages, and a progress line every 50 steps.
void CaptionerTraining::Report(const std::vector<ShardResult>& results, double lr) {
  double l = 0, aux_l = 0;
  for (const ShardResult& r : results) {
    l += r.caption;
    aux_l += r.aux;
  }
  ema_ = step_ == 0 ? l : 0.95 * ema_ + 0.05 * l;
  aux_ema_ = step_ == 0 ? aux_l : 0.95 * aux_ema_ + 0.05 * aux_l;
  if (step_ % 50 != 0) return;
  const int steps = step_ + 1;
  Say(absl::StrFormat("captioner: step %d  loss %.3f  aux %.3f  lr %.2g  grad norm %.2f (%.0f%% of steps clipped)  "
                      "%.1f steps/s  %.0f s  (ms/step %.0f: shard 0 of %d vision fwd %.0f, fwd+bwd %.0f; update %.0f)",
                      step_, ema_, aux_ema_, lr, grad_norm_ema_, 100.0 * clipped_steps_ / steps,
                      steps / std::max(1e-9, Elapsed() - train_start_), Elapsed(), 1e3 * t_step_ / steps, shards_,
                      1e3 * t_vision_ / steps, 1e3 * t_shard_ / steps, 1e3 * t_update_ / steps));
}

absl::Status CaptionerTraining::Save() {
  if (!averaged_.empty()) {
    torch::NoGradGuard no_grad;
    for (size_t g = 0; g < averaged_.size(); ++g) flat_groups_[g]->buffer().detach().copy_(averaged_[g]);
  }
  model_->eval();
  model_->SetTrainable(false);
  VIPER_RETURN_IF_ERROR(model_->SaveFolder(o_.out_dir));
  VIPER_RETURN_IF_ERROR(WriteImageProcessorConfig(proc_, o_.out_dir));
  const int64_t N = frames_.size();
  nlohmann::json info = {{"trained_by", "viper captioner train"}, {"frames", N}, {"steps", step_},
                         {"final_loss_ema", ema_}, {"seconds", Elapsed()},
                         {"image_width", o_.image_width}, {"image_height", o_.image_height},
                         {"batch_size", o_.batch_size}, {"learning_rate", o_.learning_rate},
                         {"aux_weight", o_.aux_weight}, {"aux_first_stage", o_.aux_first_stage},
                         {"vision_lr_scale", o_.vision_lr_scale}, {"final_aux_loss_ema", aux_ema_},
                         {"vision_dims", o_.vision_dims}, {"vision_depths", o_.vision_depths},
                         {"vision_strides", o_.vision_strides}, {"window_size", o_.window_size},
                         {"vision_mlp_ratio", o_.vision_mlp_ratio}, {"threads", shards_},
                         {"decay_fraction", o_.decay_fraction}, {"ema_decay", o_.ema_decay},
                         {"text_heads", o_.text_heads}, {"text_encoder_layers", o_.text_encoder_layers},
                         {"text_decoder_layers", o_.text_decoder_layers}, {"vision_head_dim", o_.vision_head_dim}};
  std::ofstream(o_.out_dir + "/training_info.json") << info.dump(1) << "\n";
  Say(absl::StrFormat("captioner: %d steps, loss %.3f, saved to %s (%.0f s)", step_, ema_, o_.out_dir, Elapsed()));
  return absl::OkStatus();
}

}  // namespace

// Data, model, targets, optimiser, steps: CaptionerTraining's declaration says what each adds.
absl::Status TrainTinyCaptioner(const CaptionerTrainOptions& o) {
  torch::set_num_threads(1);  // see `threads`: the cores are used by data-parallel shards
  CaptionerTraining training(o);  // its clock (the progress lines' seconds) starts here
  VIPER_RETURN_IF_ERROR(ValidateOptions(o));
  std::error_code ec;
  std::filesystem::create_directories(o.out_dir, ec);
  if (ec) return absl::InvalidArgumentError(absl::StrCat("cannot create ", o.out_dir, ": ", ec.message()));
  VIPER_RETURN_IF_ERROR(training.CollectData());
  training.CreateModel();
  VIPER_RETURN_IF_ERROR(training.BuildTargets());
  training.CollectParameters();
  VIPER_RETURN_IF_ERROR(training.Train());
  return training.Save();
}

}  // namespace viper::captioner_service
