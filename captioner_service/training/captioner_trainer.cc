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
#include "models/core/flat_parameters.h"
#include "models/florence2/florence2.h"
#include "models/tokenizers/tokenizer.h"
#include "models/tokenizers/wordlevel_builder.h"
#include "nlohmann/json.hpp"

namespace viper::captioner_service {

namespace {

int N_frames(const absl::StatusOr<std::vector<CaptionExample>>& f) { return static_cast<int>(f->size()); }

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

absl::Status TrainTinyCaptioner(const CaptionerTrainOptions& o) {
  auto say = [&](const std::string& s) { if (o.progress) o.progress(s); };
  torch::set_num_threads(1);  // see `threads`: the cores are used by data-parallel shards
  const auto t0 = std::chrono::steady_clock::now();
  auto elapsed = [&] { return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(); };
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
  // The architecture flags, checked by the config's own validation before minutes of frame
  // collection (the vocabulary size is not known yet; any positive one checks the rest).
  if (absl::Status valid = models::ValidateFlorence2Config(TinyCaptionerConfig(/*vocab_size=*/4, o), "captioner train");
      !valid.ok()) {
    return valid;
  }
  std::error_code ec;
  std::filesystem::create_directories(o.out_dir, ec);
  if (ec) return absl::InvalidArgumentError(absl::StrCat("cannot create ", o.out_dir, ": ", ec.message()));

  FrameCollectionOptions fo;
  fo.split = env::Split::kTrain;
  fo.max_games = o.max_games;
  fo.seed = env::kDefaultGenerationSeed;
  fo.threads = o.threads;
  // Frames are kept at the model's input size (what the image processor would resize them to), so
  // that many fit in memory; the number of games bounds them.
  fo.stored_width = o.image_width;
  fo.stored_height = o.image_height;
  fo.max_frames = std::numeric_limits<size_t>::max();
  // Each stage's feature grid; regions are counted on the finest grid that is supervised.
  if (o.vision_strides.size() != 4) return absl::InvalidArgumentError("vision_strides: four strides expected");
  for (int64_t stride : o.vision_strides) {
    if (stride < 1) return absl::InvalidArgumentError("vision_strides must be >= 1");
  }
  const std::vector<int> stage_rows = StageGrids(o.image_height, o.vision_strides);
  const std::vector<int> stage_cols = StageGrids(o.image_width, o.vision_strides);
  const int first_stage = std::clamp(o.aux_first_stage, 1, 3);
  fo.region_rows = stage_rows[first_stage];
  fo.region_cols = stage_cols[first_stage];
  for (int st = first_stage + 1; st < 4; ++st) {
    if (fo.region_rows % stage_rows[st] != 0 || fo.region_cols % stage_cols[st] != 0) {
      return absl::InvalidArgumentError(absl::StrFormat(
          "image size %dx%d: DaViT stage %d's %dx%d grid does not divide stage %d's %dx%d, so the presence "
          "targets cannot be pooled; choose sides that the strides divide, or a later aux_first_stage",
          o.image_width, o.image_height, st, stage_cols[st], stage_rows[st], first_stage, fo.region_cols,
          fo.region_rows));
    }
  }
  auto frames = CollectFrames(fo);
  if (!frames.ok()) return frames.status();
  say(absl::StrFormat("captioner: %d distinct training frames from %d train games (%.0f s)", frames->size(),
                      o.max_games, elapsed()));

  // Vocabulary: every word of the descriptions and of the task prompts.
  std::set<std::string> words;
  for (const auto& ex : *frames) {
    for (absl::string_view w : absl::StrSplit(ex.description, ' ', absl::SkipEmpty())) words.insert(std::string(w));
  }
  for (const auto& [tag, prompt] : FlorenceTaskPrompts()) {
    for (absl::string_view w : absl::StrSplit(prompt, ' ', absl::SkipEmpty())) words.insert(std::string(w));
  }
  const std::string tok_path = o.out_dir + "/tokenizer.json";
  if (absl::Status s = models::WriteWordLevelTokenizerJson(tok_path, std::vector<std::string>(words.begin(), words.end()));
      !s.ok()) return s;
  auto tokenizer = models::LoadTokenizer(tok_path);
  if (!tokenizer.ok()) return tokenizer.status();

  ImageProcessorConfig proc;
  proc.height = o.image_height;
  proc.width = o.image_width;
  models::Florence2Config config = TinyCaptionerConfig((*tokenizer)->vocab_size(), o);
  auto model = models::Florence2ModelImpl::Random(config, o.seed);
  model->SetTrainable(true);
  model->train();

  // The worker threads of the data-parallel steps (below).
  const int shards = std::clamp(o.threads, 1, o.batch_size);
  ParallelRunner runner(shards, [] { torch::set_num_threads(1); });
  // The frames stay RGB8 at the input size (a quarter of float32's memory); each shard normalises
  // its own frames with the image processor's code, so training sees what captioning sees (the
  // losses are the same to the last digit as with all frames normalised up front). That took ~5 s
  // at 96 px (~18 s at 144), and the process peaked at 3.76 GB against 1.23 GB now.
  for (size_t i = 0; i < frames->size(); ++i) {
    const Image& img = (*frames)[i].image;
    if (img.width != proc.width || img.height != proc.height ||
        img.rgb.size() != static_cast<size_t>(proc.width) * proc.height * 3) {
      return absl::InternalError(absl::StrCat("frame ", i, " is ", img.width, "x", img.height, ", not the input size ",
                                              proc.width, "x", proc.height));
    }
  }
  say(absl::StrFormat("captioner: %d frames kept as RGB8 at %dx%d (%.0f MB)", N_frames(frames), proc.width,
                      proc.height, frames->size() * 3.0 * proc.width * proc.height / 1e6));
  // Targets as [bos] words [eos], decoder input shifted right.
  const auto& tc = config.text;
  std::vector<std::vector<int64_t>> targets;
  size_t max_len = 0;
  for (const auto& ex : *frames) {
    std::vector<int64_t> t = {tc.bos_token_id};
    for (int32_t id : (*tokenizer)->Encode(ex.description, /*add_special_tokens=*/false)) t.push_back(id);
    t.push_back(tc.eos_token_id);
    max_len = std::max(max_len, t.size());
    targets.push_back(std::move(t));
  }
  if (static_cast<int64_t>(max_len) + 1 > tc.max_position_embeddings) {
    return absl::InternalError(absl::StrCat("descriptions of ", max_len, " tokens exceed the decoder's positions"));
  }
  const int64_t N = frames->size(), U = max_len;
  auto labels = torch::full({N, U}, tc.pad_token_id, torch::kInt64);
  auto dec_in = torch::full({N, U}, tc.pad_token_id, torch::kInt64);
  for (int64_t i = 0; i < N; ++i) {
    const auto& t = targets[i];
    for (size_t j = 0; j < t.size(); ++j) {
      labels[i][j] = t[j];
      dec_in[i][j] = j == 0 ? tc.decoder_start_token_id : t[j - 1];
    }
  }
  auto dec_mask = dec_in.ne(tc.pad_token_id);
  dec_mask.select(1, 0).fill_(true);
  // Dense presence targets over every entity type seen (objects, receptacles, lamps): for the
  // image tokens [N, 1 + g*g, K] (token 0, the spatial mean, is "anywhere in the frame", token
  // 1 + i*g + j grid cell (i, j)), and for the raw features of stages first_stage..2 [N, g_s², K].
  // Localised labels teach the tower shapes far faster than the caption loss alone.
  std::map<std::string, int64_t> type_index;
  for (const auto& ex : *frames) {
    for (const auto& t : ex.visible_objects) type_index.emplace(t, 0);
    for (const auto& r : ex.regions) type_index.emplace(r.type, 0);
  }
  int64_t k = 0;
  for (auto& [name, i] : type_index) i = k++;
  k = std::max<int64_t>(1, k);
  const int fine_rows = fo.region_rows, fine_cols = fo.region_cols;
  // uint8 to keep the finer grids small; converted per batch.
  auto cell_targets = [&](int gr, int gc) {
    const int cells = gr * gc;
    auto t = torch::zeros({N, cells, k}, torch::kUInt8);
    auto acc = t.accessor<uint8_t, 3>();
    // Fine cells per cell, down and across: a stage's grid is the finer one's over the strides
    // between them, which divide it exactly (checked before the frames are collected).
    const int fr = fine_rows / gr, fc = fine_cols / gc;
    const double cell_area = (fo.image_size / static_cast<double>(gr)) * (fo.image_size / static_cast<double>(gc));
    std::vector<int32_t> counts(cells);
    for (int64_t i = 0; i < N; ++i) {
      for (const auto& r : (*frames)[i].regions) {
        std::fill(counts.begin(), counts.end(), 0);
        for (int y = 0; y < fine_rows; ++y) {
          for (int x = 0; x < fine_cols; ++x) counts[(y / fr) * gc + x / fc] += r.cell_pixels[y * fine_cols + x];
        }
        const int32_t most = *std::max_element(counts.begin(), counts.end());
        // A cell holds the type when it covers 1% of the cell, or is where most of a tiny one is.
        for (int c = 0; c < cells; ++c) {
          if (counts[c] > 0 && (counts[c] >= 0.01 * cell_area || counts[c] == most)) acc[i][c][type_index.at(r.type)] = 1;
        }
      }
    }
    return t;
  };
  auto global = torch::zeros({N, 1, k}, torch::kUInt8);
  for (int64_t i = 0; i < N; ++i) {
    for (const auto& t : (*frames)[i].visible_objects) global[i][0][type_index.at(t)] = 1;
    for (const auto& r : (*frames)[i].regions) {
      if (*std::max_element(r.cell_pixels.begin(), r.cell_pixels.end()) > 0) global[i][0][type_index.at(r.type)] = 1;
    }
  }
  auto presence = torch::cat({global, cell_targets(stage_rows[3], stage_cols[3])}, 1);
  torch::manual_seed(o.seed);  // the presence heads' initialisation, so a run repeats
  std::vector<torch::Tensor> stage_presence;  // stages first_stage..2
  std::vector<torch::nn::Linear> stage_heads;
  for (int st = first_stage; st < 3; ++st) {
    stage_presence.push_back(cell_targets(stage_rows[st], stage_cols[st]));
    stage_heads.emplace_back(torch::nn::LinearOptions(config.vision.embed_dim[st], k));
  }
  {
    double len_sum = 0;
    for (const auto& t : targets) len_sum += t.size();
    // The presence loss of the best image-blind predictor (per-type frequencies), for comparison.
    auto f = presence.to(torch::kFloat32).mean(0).clamp(1e-6, 1 - 1e-6);  // per token and type
    const double prior_bce = -(f * f.log() + (1 - f) * (1 - f).log()).sum(1).mean().item<double>();
    say(absl::StrFormat("captioner: %d entity types on a %dx%d grid, targets %.1f tokens on average (max %d), "
                        "image-blind presence loss %.3f", k, stage_cols[3], stage_rows[3], len_sum / N, max_len, prior_bce));
  }
  torch::nn::Linear aux_head(torch::nn::LinearOptions(config.text.d_model, presence.size(2)));
  auto prompt = std::vector<int64_t>();
  for (int32_t id : (*tokenizer)->Encode(FlorenceTaskPrompts().at("<DETAILED_CAPTION>"), true)) prompt.push_back(id);
  auto prompt_t = torch::tensor(prompt, torch::kInt64).unsqueeze(0);

  // Two groups: the text model, and the vision side (tower, projector, presence head), which may
  // take a larger learning rate.
  std::vector<torch::Tensor> params;
  std::vector<bool> is_vision;  // per entry of params
  std::set<const void*> vision_set, listed;
  for (const auto& [name, t] : model->NamedTensors()) {
    if (name.find("vision_tower") != std::string::npos || name.find("multi_modal_projector") != std::string::npos) {
      vision_set.insert(t.unsafeGetTensorImpl());
    }
  }
  for (auto& p : model->parameters()) {
    if (!p.requires_grad() || !listed.insert(p.unsafeGetTensorImpl()).second) continue;  // tied: once
    params.push_back(p);
    is_vision.push_back(vision_set.count(p.unsafeGetTensorImpl()) > 0);
  }
  if (o.aux_weight > 0) {
    std::vector<torch::Tensor> head_params = aux_head->parameters();
    for (auto& h : stage_heads) for (auto& p : h->parameters()) head_params.push_back(p);
    for (auto& p : head_params) {
      params.push_back(p);
      is_vision.push_back(true);
    }
  }
  {
    int64_t side[2] = {0, 0};  // text, vision
    for (size_t p = 0; p < params.size(); ++p) side[is_vision[p] ? 1 : 0] += params[p].numel();
    say(absl::StrFormat("captioner: %d text and %d vision-side parameters", side[0], side[1]));
  }
  // Two optimiser groups, the text model and the vision side (tower, projector, presence heads),
  // which may take a larger learning rate. Each is one flat buffer (see FlatParameters), made after
  // the first step, when the parameters that get no gradient are known: they are left out, as
  // AdamW skipped them before.
  std::vector<std::vector<size_t>> group_members(2);  // indices into params
  std::vector<std::unique_ptr<models::FlatParameters>> flat_groups;
  // [group][shard]: each shard's gradients laid out like its group's buffer, reused every step.
  std::vector<std::vector<torch::Tensor>> shard_grads;
  std::unique_ptr<torch::optim::AdamW> opt;
  std::vector<torch::Tensor> averaged;  // [group]: the moving average of its buffer (ema_decay > 0)
  Rng rng(o.seed);
  const double budget_s = o.minutes * 60.0;
  const double train_start = elapsed();
  double ema = 0, aux_ema = 0, grad_norm_ema = 0;
  int clipped_steps = 0;  // steps whose gradient norm exceeded the clip (1.0)
  // Seconds: shard 0's pixels and vision forward, its forward+backward, the optimiser update, the whole step.
  double t_vision = 0, t_shard = 0, t_update = 0, t_step = 0;
  // One shard's summed loss, normalised by the whole batch's token and frame counts so that the
  // shards' losses (and gradients) add up to the batch's.
  struct ShardResult {
    double caption = 0, aux = 0;
    std::vector<torch::Tensor> grads;
  };
  std::vector<torch::Tensor> shard_pixels;  // [batch_size, 3, height, width] per shard
  for (int sh = 0; sh < shards; ++sh) shard_pixels.push_back(torch::empty({o.batch_size, 3, proc.height, proc.width}));
  auto run_shard = [&](int shard, const std::vector<int64_t>& idx, double batch_tokens) {
    const bool timed = shard == 0;
    ShardResult r;
    const double t_start = elapsed();
    // idx comes longest target first (the shards are built in that order), as the decoder runs
    // below need (DecoderLengthRuns checks it).
    const int64_t n = static_cast<int64_t>(idx.size());
    auto index = torch::tensor(idx, torch::kInt64);
    torch::Tensor loss, caption_loss;
    std::vector<models::DaViTFeatures> stages;
    std::vector<const Image*> images;
    for (int64_t i : idx) images.push_back(&(*frames)[i].image);
    // The shard's buffer, reused every step (its graph is gone once the gradients are computed).
    torch::Tensor pixels = shard_pixels[shard].narrow(0, 0, n);
    const absl::Status preprocessed = PreprocessImagesInto(images, proc, pixels);
    TORCH_CHECK(preprocessed.ok(), "preprocessing a batch: ", preprocessed.ToString());  // sizes checked above
    auto image_tokens = model->EncodeImage(pixels, &stages);
    if (timed) t_vision += elapsed() - t_start;
    auto enc = model->EncodeWithImageTokens(image_tokens, prompt_t.expand({n, prompt_t.size(1)}));
    // The decoder runs over consecutive runs of frames, each only as long as its longest target
    // (the same loss as one padded pass: padding is masked). A pass costs about as much as 48
    // target tokens of padding.
    std::vector<size_t> lengths;
    for (int64_t i : idx) lengths.push_back(targets[i].size());
    const std::vector<size_t> starts = DecoderLengthRuns(lengths, /*pass_cost=*/48);
    for (size_t g = 0; g < starts.size(); ++g) {
      const int64_t a = static_cast<int64_t>(starts[g]);
      const int64_t rows = (g + 1 < starts.size() ? static_cast<int64_t>(starts[g + 1]) : n) - a;
      const int64_t ub = static_cast<int64_t>(lengths[a]);
      auto run = index.narrow(0, a, rows);
      models::Florence2ModelImpl::EncoderOutput part{enc.hidden.narrow(0, a, rows), enc.mask.narrow(0, a, rows)};
      auto logits = model->DecodeLogits(dec_in.index_select(0, run).narrow(1, 0, ub),
                                        dec_mask.index_select(0, run).narrow(1, 0, ub), part);
      auto lab = labels.index_select(0, run).narrow(1, 0, ub);
      auto ce = torch::nn::functional::cross_entropy(
          logits.reshape({-1, logits.size(-1)}), lab.reshape({-1}),
          torch::nn::functional::CrossEntropyFuncOptions().ignore_index(tc.pad_token_id).reduction(torch::kSum));
      caption_loss = caption_loss.defined() ? caption_loss + ce : ce;
    }
    caption_loss = caption_loss / batch_tokens;
    loss = caption_loss;
    if (o.aux_weight > 0) {
      TORCH_CHECK(image_tokens.size(1) == presence.size(1), "image tokens ", image_tokens.sizes(),
                  " do not match the presence grid ", presence.sizes());
      // Summed over types, averaged over tokens and frames (a mean over ~90 types would scale the
      // signal down ~90x); each supervised stage counts alike.
      auto bce = [&](const torch::Tensor& logits, const torch::Tensor& targets) {
        return torch::nn::functional::binary_cross_entropy_with_logits(
                   logits, targets.index_select(0, index).to(torch::kFloat32),
                   torch::nn::functional::BinaryCrossEntropyWithLogitsFuncOptions().reduction(torch::kSum)) /
               static_cast<double>(o.batch_size * targets.size(1));
      };
      auto aux = bce(aux_head(image_tokens), presence);
      for (size_t h = 0; h < stage_heads.size(); ++h) {
        aux = aux + bce(stage_heads[h](stages[first_stage + h].tokens), stage_presence[h]);
      }
      r.aux = aux.item<double>();
      loss = loss + o.aux_weight * aux;
    }
    r.caption = caption_loss.item<double>();
    r.grads = torch::autograd::grad({loss}, params, /*grad_outputs=*/{}, /*retain_graph=*/false,
                                    /*create_graph=*/false, /*allow_unused=*/true);
    if (timed) t_shard += elapsed() - t_start;
    return r;
  };
  std::vector<size_t> left_out;  // indices into params without a slot (no gradient at step 0)
  auto flatten_shard = [&](int sh, const ShardResult& r) {
    for (size_t g = 0; g < flat_groups.size(); ++g) {
      std::vector<torch::Tensor> grads;
      for (size_t p : group_members[g]) grads.push_back(r.grads[p]);
      flat_groups[g]->FlattenInto(grads, shard_grads[g][sh]);
    }
    // If one of them got a gradient later, it would be ignored.
    for (size_t p : left_out) {
      TORCH_CHECK(!r.grads[p].defined(), "parameter ", p, " got a gradient after an unused first step: it has no optimiser slot");
    }
  };
  int step = 0;
  for (; step < o.max_steps && elapsed() - train_start < budget_s; ++step) {
    const double t_begin = elapsed();
    std::vector<int64_t> idx;
    for (int b = 0; b < o.batch_size; ++b) idx.push_back(static_cast<int64_t>(rng.Uniform(N)));
    double batch_tokens = 0;
    for (int64_t i : idx) batch_tokens += targets[i].size();
    // Data parallelism over the cores, one intra-op thread each, since libtorch's own threading
    // gained only 1.24x on two cores (most ops are too small to split). Each shard decodes up to
    // its longest target, so shards of similar cost are built longest target first: a frame goes
    // to the shard whose cost, frames x (kFrameCost + longest target), grows least.
    constexpr double kFrameCost = 100;  // vision + encoder per frame, in decoder-token units (FLOPs)
    std::sort(idx.begin(), idx.end(), [&](int64_t a, int64_t b) {
      return targets[a].size() != targets[b].size() ? targets[a].size() > targets[b].size() : a < b;
    });
    std::vector<std::vector<int64_t>> shard_idx(shards);
    for (int64_t i : idx) {
      int best = 0;
      double best_cost = 0;
      for (int sh = 0; sh < shards; ++sh) {
        const auto& s = shard_idx[sh];
        const double longest = static_cast<double>(s.empty() ? targets[i].size() : targets[s.front()].size());
        const double cost = (s.size() + 1) * (kFrameCost + longest);
        if (sh == 0 || cost < best_cost) best = sh, best_cost = cost;
      }
      shard_idx[best].push_back(i);
    }
    std::vector<ShardResult> results(shards);
    const absl::Status ran = runner.Run([&](int sh) {
      results[sh] = run_shard(sh, shard_idx[sh], batch_tokens);
      if (!flat_groups.empty()) flatten_shard(sh, results[sh]);  // from step 1 on, in parallel
    });
    if (!ran.ok()) return absl::InternalError(absl::StrCat("captioner training step ", step, ": ", ran.message()));
    const double t_update_start = elapsed();
    if (!opt) {
      for (size_t p = 0; p < params.size(); ++p) {
        bool used = false;
        for (const ShardResult& r : results) used = used || r.grads[p].defined();
        (used ? group_members[is_vision[p] ? 1 : 0] : left_out).push_back(p);
      }
      std::vector<torch::optim::OptimizerParamGroup> groups;
      for (const auto& members : group_members) {
        if (members.empty()) return absl::InternalError("captioner training: an optimiser group got no gradient");
        std::vector<torch::Tensor> group_params;
        for (size_t p : members) group_params.push_back(params[p]);
        flat_groups.push_back(std::make_unique<models::FlatParameters>(group_params));
        shard_grads.emplace_back();
        for (int sh = 0; sh < shards; ++sh) shard_grads.back().push_back(torch::empty({flat_groups.back()->numel()}));
        groups.emplace_back(std::vector<torch::Tensor>{flat_groups.back()->buffer()},
                            std::make_unique<torch::optim::AdamWOptions>(
                                torch::optim::AdamWOptions(o.learning_rate).weight_decay(0.01)));
      }
      opt = std::make_unique<torch::optim::AdamW>(std::move(groups),
                                                  torch::optim::AdamWOptions(o.learning_rate).weight_decay(0.01));
      const absl::Status flattened = runner.Run([&](int sh) { flatten_shard(sh, results[sh]); });
      if (!flattened.ok()) return absl::InternalError(absl::StrCat("captioner training step 0: ", flattened.message()));
    }
    // Gradients summed in shard order, so a run is reproducible for a given shard count.
    std::vector<torch::Tensor> buffers;
    for (size_t g = 0; g < flat_groups.size(); ++g) {
      torch::Tensor& sum = shard_grads[g][0];
      for (int sh = 1; sh < shards; ++sh) sum.add_(shard_grads[g][sh]);
      flat_groups[g]->buffer().mutable_grad() = sum;
      buffers.push_back(flat_groups[g]->buffer());
    }
    // Linear warm-up, constant, then cosine decay over the last decay_fraction of the budget.
    const double frac = std::min(1.0, std::max((elapsed() - train_start) / budget_s,
                                               static_cast<double>(step) / o.max_steps));
    const double hold = 1.0 - o.decay_fraction;
    const double decay = frac < hold ? 1.0 : 0.5 * (1 + std::cos(M_PI * (frac - hold) / o.decay_fraction));
    const double lr = o.learning_rate * std::min(1.0, (step + 1) / 50.0) * decay;
    static_cast<torch::optim::AdamWOptions&>(opt->param_groups()[0].options()).lr(lr);
    static_cast<torch::optim::AdamWOptions&>(opt->param_groups()[1].options()).lr(lr * o.vision_lr_scale);
    const double grad_norm = torch::nn::utils::clip_grad_norm_(buffers, 1.0);
    grad_norm_ema = step == 0 ? grad_norm : 0.95 * grad_norm_ema + 0.05 * grad_norm;
    clipped_steps += grad_norm > 1.0;
    opt->step();
    if (o.ema_decay > 0) {
      torch::NoGradGuard no_grad;
      for (size_t g = 0; g < flat_groups.size(); ++g) {
        const torch::Tensor& trained = flat_groups[g]->buffer();
        if (averaged.size() <= g) averaged.push_back(trained.detach().clone());
        else averaged[g].mul_(o.ema_decay).add_(trained.detach(), 1 - o.ema_decay);
      }
    }
    t_update += elapsed() - t_update_start;
    t_step += elapsed() - t_begin;
    double l = 0, aux_l = 0;
    for (const ShardResult& r : results) {
      l += r.caption;
      aux_l += r.aux;
    }
    ema = step == 0 ? l : 0.95 * ema + 0.05 * l;
    aux_ema = step == 0 ? aux_l : 0.95 * aux_ema + 0.05 * aux_l;
    if (step % 50 == 0) {
      say(absl::StrFormat("captioner: step %d  loss %.3f  aux %.3f  lr %.2g  grad norm %.2f (%.0f%% of steps clipped)  "
                          "%.1f steps/s  %.0f s  (ms/step %.0f: shard 0 of %d vision fwd %.0f, fwd+bwd %.0f; update %.0f)",
                          step, ema, aux_ema, lr, grad_norm_ema, 100.0 * clipped_steps / (step + 1),
                          (step + 1) / std::max(1e-9, elapsed() - train_start), elapsed(), 1e3 * t_step / (step + 1),
                          shards, 1e3 * t_vision / (step + 1), 1e3 * t_shard / (step + 1), 1e3 * t_update / (step + 1)));
    }
  }
  if (!averaged.empty()) {
    torch::NoGradGuard no_grad;
    for (size_t g = 0; g < averaged.size(); ++g) flat_groups[g]->buffer().detach().copy_(averaged[g]);
  }
  model->eval();
  model->SetTrainable(false);
  if (absl::Status s = model->SaveFolder(o.out_dir); !s.ok()) return s;
  if (absl::Status s = WriteImageProcessorConfig(proc, o.out_dir); !s.ok()) return s;
  nlohmann::json info = {{"trained_by", "viper captioner train"}, {"frames", N}, {"steps", step},
                         {"final_loss_ema", ema}, {"seconds", elapsed()}, {"image_width", o.image_width}, {"image_height", o.image_height},
                         {"batch_size", o.batch_size}, {"learning_rate", o.learning_rate},
                         {"aux_weight", o.aux_weight}, {"aux_first_stage", o.aux_first_stage}, {"vision_lr_scale", o.vision_lr_scale}, {"final_aux_loss_ema", aux_ema},
                         {"vision_dims", o.vision_dims}, {"vision_depths", o.vision_depths},
                         {"vision_strides", o.vision_strides}, {"window_size", o.window_size}, {"vision_mlp_ratio", o.vision_mlp_ratio},
                         {"threads", shards}, {"decay_fraction", o.decay_fraction}, {"ema_decay", o.ema_decay},
                         {"text_heads", o.text_heads}, {"text_encoder_layers", o.text_encoder_layers}, {"text_decoder_layers", o.text_decoder_layers}, {"vision_head_dim", o.vision_head_dim}};
  std::ofstream(o.out_dir + "/training_info.json") << info.dump(1) << "\n";
  say(absl::StrFormat("captioner: %d steps, loss %.3f, saved to %s (%.0f s)", step, ema, o.out_dir, elapsed()));
  return absl::OkStatus();
}

}  // namespace viper::captioner_service
