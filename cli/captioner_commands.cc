#include <malloc.h>

#include <chrono>
#include <iostream>

#include "absl/strings/numbers.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "captioner_service/training/caption_dataset.h"
#include "captioner_service/training/captioner_trainer.h"
#include "captioner_service/florence/florence_captioner.h"
#include "cli/commands.h"
#include "nlohmann/json.hpp"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace viper::cli {

using nlohmann::json;

namespace {
void AddCaptionFlags(ArgParser& p) {
  p.AddString("task", "<DETAILED_CAPTION>", "Florence-2 task tag (or free prompt text)");
  p.AddInt("max-new-tokens", 64, "decoding length cap");
  p.AddInt("beams", 1, "beam width (1 = greedy)");
  p.AddDouble("repetition-penalty", 1.08, "HF repetition penalty");
  p.AddInt("no-repeat-ngram", 3, "ban repeated n-grams of this size (0 = off)");
}
captioner_service::CaptionSettings SettingsFromFlags(const ArgParser& p) {
  captioner_service::CaptionSettings s;
  s.task = p.GetString("task");
  s.max_new_tokens = static_cast<int>(p.GetInt("max-new-tokens"));
  s.num_beams = static_cast<int>(p.GetInt("beams"));
  s.repetition_penalty = p.GetDouble("repetition-penalty");
  s.no_repeat_ngram_size = static_cast<int>(p.GetInt("no-repeat-ngram"));
  return s;
}
}  // namespace

int CaptionerTrain(const Args& args) {
  ArgParser p("captioner train", "Trains the embedded tiny Florence-2 captioner on household-environment frames "
                                 "and their ground-truth descriptions; writes a Hugging Face folder.");
  const captioner_service::CaptionerTrainOptions d;  // the flags' defaults are the options' defaults
  p.AddString("out", "runs/captioner", "output model folder");
  p.AddDouble("minutes", d.minutes, "optimisation time budget (0 with --max-steps: steps only, the same training on any machine)");
  p.AddInt("games", d.max_games, "train-split games to collect frames from");
  p.AddInt("batch", d.batch_size, "batch size");
  p.AddDouble("lr", d.learning_rate, "peak learning rate");
  p.AddString("image-size", absl::StrCat(d.image_width, "x", d.image_height),
              "model input size, WIDTHxHEIGHT (or one number for a square)");
  p.AddInt("seed", static_cast<int64_t>(d.seed), "initialisation seed");
  p.AddDouble("aux-weight", d.aux_weight, "weight of the auxiliary object-presence loss (0 = off)");
  p.AddInt("aux-first-stage", d.aux_first_stage, "also supervise presence on DaViT stages from this one (1-3; 3 = image tokens only)");
  p.AddString("vision-dims", absl::StrJoin(d.vision_dims, ","), "DaViT stage widths, comma-separated (four stages)");
  p.AddString("vision-depths", absl::StrJoin(d.vision_depths, ","), "DaViT blocks per stage, comma-separated (0 = just the patch embedding)");
  p.AddString("vision-strides", absl::StrJoin(d.vision_strides, ","),
              "DaViT patch-embedding strides per stage, comma-separated (Florence-2: 4,2,2,2)");
  p.AddInt("window", d.window_size, "DaViT window attention size");
  p.AddDouble("vision-mlp-ratio", d.vision_mlp_ratio, "DaViT MLP width relative to the stage width (Florence-2: 4)");
  p.AddInt("text-heads", d.text_heads, "attention heads of the text encoder and decoder (must divide 128)");
  p.AddInt("encoder-layers", d.text_encoder_layers, "text encoder layers");
  p.AddInt("decoder-layers", d.text_decoder_layers, "text decoder layers");
  p.AddInt("vision-head-dim", d.vision_head_dim, "DaViT channels per attention head (1 to 4 heads a stage)");
  p.AddDouble("decay-fraction", d.decay_fraction, "last fraction of the budget over which the learning rate decays to 0");
  p.AddDouble("ema-decay", d.ema_decay, "save a moving average of the weights with this decay per step (0 = off)");
  p.AddDouble("vision-lr-scale", d.vision_lr_scale, "vision-side learning rate relative to --lr");
  p.AddInt("threads", d.threads, "data-parallel worker threads, one core each (each takes 1/N of every batch)");
  p.AddInt("max-steps", d.max_steps, "stop after this many steps (the schedule then follows steps)");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  captioner_service::CaptionerTrainOptions o;
  o.out_dir = p.GetString("out");
  o.minutes = p.GetDouble("minutes");
  o.max_games = static_cast<int>(p.GetInt("games"));
  o.batch_size = static_cast<int>(p.GetInt("batch"));
  o.learning_rate = p.GetDouble("lr");
  o.seed = static_cast<uint64_t>(p.GetInt("seed"));
  o.aux_weight = p.GetDouble("aux-weight");
  o.vision_lr_scale = p.GetDouble("vision-lr-scale");
  o.decay_fraction = p.GetDouble("decay-fraction");
  o.ema_decay = p.GetDouble("ema-decay");
  o.aux_first_stage = static_cast<int>(p.GetInt("aux-first-stage"));
  o.max_steps = static_cast<int>(p.GetInt("max-steps"));
  o.threads = static_cast<int>(p.GetInt("threads"));
  o.window_size = static_cast<int>(p.GetInt("window"));
  o.vision_mlp_ratio = p.GetDouble("vision-mlp-ratio");
  o.text_heads = static_cast<int>(p.GetInt("text-heads"));
  o.vision_head_dim = static_cast<int>(p.GetInt("vision-head-dim"));
  o.text_encoder_layers = static_cast<int>(p.GetInt("encoder-layers"));
  o.text_decoder_layers = static_cast<int>(p.GetInt("decoder-layers"));
  auto int_list = [&](const std::string& flag, int64_t min, std::vector<int64_t>* out) {
    out->clear();
    for (absl::string_view d : absl::StrSplit(p.GetString(flag), ',', absl::SkipEmpty())) {
      int64_t v = 0;
      if (!absl::SimpleAtoi(d, &v) || v < min) return false;
      out->push_back(v);
    }
    return out->size() == 4;
  };
  {
    const std::vector<std::string> sides = absl::StrSplit(p.GetString("image-size"), 'x');
    const bool parsed = (sides.size() == 1 || sides.size() == 2) && absl::SimpleAtoi(sides[0], &o.image_width) &&
                        absl::SimpleAtoi(sides.back(), &o.image_height);
    if (!parsed || o.image_width < 32 || o.image_height < 32) {
      return Fail(absl::InvalidArgumentError(absl::StrCat("--image-size: WIDTHxHEIGHT or one side, each >= 32, got '",
                                                          p.GetString("image-size"), "'")));
    }
  }
  if (!int_list("vision-dims", 1, &o.vision_dims) || !int_list("vision-depths", 0, &o.vision_depths) ||
      !int_list("vision-strides", 1, &o.vision_strides) ||
      o.window_size < 1) {
    return Fail(absl::InvalidArgumentError("--vision-dims: four widths >= 1, --vision-depths: four counts >= 0, "
                                           "--vision-strides: four strides >= 1, --window >= 1"));
  }
  // decay_fraction, the architecture (vision_mlp_ratio, text_heads, ...) and threads are checked by TrainTinyCaptioner first.
  const bool step_budget = o.max_steps < d.max_steps;
  if (!(o.minutes > 0 || (o.minutes == 0 && step_budget)) || o.max_steps < 1 || o.max_games < 1 ||
      o.batch_size < 1) {
    return Fail(absl::InvalidArgumentError(
        "--minutes > 0 (or 0 with --max-steps: a step budget only), --max-steps >= 1, --games >= 1, "
        "--batch >= 1"));
  }
  o.progress = [](const std::string& line) { std::cout << line << std::endl; };
  // Large blocks stay in glibc's heap: the optimiser's ~6 MB temporaries would otherwise be mapped
  // and unmapped every step, their pages faulted in again (the update took 20 ms instead of 3-4
  // with 2,000 games).
  mallopt(M_MMAP_THRESHOLD, 64 << 20);
  mallopt(M_TRIM_THRESHOLD, 256 << 20);
  if (absl::Status s = captioner_service::TrainTinyCaptioner(o); !s.ok()) return Fail(s);
  return 0;
}

int CaptionerEval(const Args& args) {
  ArgParser p("captioner eval", "Captions frames of a split and scores object mentions against the renderer's "
                                "ground truth (micro precision and recall over visible object types).");
  p.AddString("model", "runs/captioner", "captioner model folder");
  p.AddString("split", "valid_unseen", "split to draw frames from");
  p.AddInt("games", 134, "games to collect frames from");
  p.AddInt("max-frames", 600, "frames to caption");
  p.AddInt("batch", 16, "captioning batch size");
  p.AddInt("examples", 3, "example captions to print");
  p.AddBool("json", "print JSON");
  p.AddBool("oracle", "score the ground-truth descriptions instead of captions (the metric's ceiling)");
  AddCaptionFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  auto split = env::ParseSplit(p.GetString("split"));
  if (!split.ok()) return Fail(split.status());
  auto cap = captioner_service::FlorenceCaptioner::Load(p.GetString("model"));
  if (!cap.ok()) return Fail(cap.status());
  captioner_service::FrameCollectionOptions fo;
  fo.split = *split;
  fo.max_games = static_cast<int>(p.GetInt("games"));
  fo.max_frames = static_cast<size_t>(p.GetInt("max-frames"));
  auto frames = captioner_service::CollectFrames(fo);
  if (!frames.ok()) return Fail(frames.status());
  const auto settings = SettingsFromFlags(p);
  captioner_service::MentionScore score;
  int exact = 0;
  json examples = json::array();
  const auto start = std::chrono::steady_clock::now();
  const size_t batch = std::max<int64_t>(1, p.GetInt("batch"));
  for (size_t i = 0; i < frames->size(); i += batch) {
    std::vector<const captioner_service::Image*> imgs;
    for (size_t j = i; j < std::min(frames->size(), i + batch); ++j) imgs.push_back(&(*frames)[j].image);
    auto caps = (*cap)->Caption(imgs, settings);
    if (!caps.ok()) return Fail(caps.status());
    if (p.GetBool("oracle")) {
      for (size_t j = 0; j < caps->size(); ++j) (*caps)[j] = (*frames)[i + j].description;
    }
    for (size_t j = 0; j < caps->size(); ++j) {
      const auto& ex = (*frames)[i + j];
      score.Add(ex.visible_objects, captioner_service::MentionedObjects((*caps)[j]));
      exact += (*caps)[j] == ex.description;
      if (static_cast<int64_t>(examples.size()) < p.GetInt("examples")) {
        examples.push_back({{"caption", (*caps)[j]}, {"truth", ex.description}});
      }
    }
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  json out = {{"model", p.GetString("model")}, {"model_id", (*cap)->model_id()}, {"split", p.GetString("split")},
              {"frames", frames->size()}, {"object_mention_precision", score.precision()},
              {"object_mention_recall", score.recall()}, {"true_positives", score.true_positives},
              {"false_positives", score.false_positives}, {"false_negatives", score.false_negatives},
              {"exact_match", frames->empty() ? 0.0 : static_cast<double>(exact) / frames->size()},
              {"captions_per_s", frames->size() / seconds}, {"examples", examples}};
  std::cout << out.dump(1) << "\n";
  return 0;
}

int Caption(const Args& args) {
  ArgParser p("caption", "Prints a caption for each image file (PNG/JPEG).");
  p.AddString("model", "runs/captioner", "captioner model folder (a Florence-2 HF folder or the trained tiny one)");
  AddCaptionFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  if (p.positional().empty()) return Fail(absl::InvalidArgumentError("caption: give one or more image files"));
  std::vector<captioner_service::Image> images;
  for (const auto& path : p.positional()) {
    cv::Mat bgr = cv::imread(path, cv::IMREAD_COLOR);
    if (bgr.empty()) return Fail(absl::InvalidArgumentError(absl::StrCat("cannot read image ", path)));
    cv::Mat rgb;
    cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
    images.push_back({rgb.cols, rgb.rows, std::string(reinterpret_cast<const char*>(rgb.data), rgb.total() * 3)});
  }
  auto cap = captioner_service::FlorenceCaptioner::Load(p.GetString("model"));
  if (!cap.ok()) return Fail(cap.status());
  std::vector<const captioner_service::Image*> ptrs;
  for (const auto& i : images) ptrs.push_back(&i);
  auto caps = (*cap)->Caption(ptrs, SettingsFromFlags(p));
  if (!caps.ok()) return Fail(caps.status());
  for (size_t i = 0; i < caps->size(); ++i) std::cout << p.positional()[i] << ": " << (*caps)[i] << "\n";
  return 0;
}

}  // namespace viper::cli

namespace viper::cli {
// Diagnostic: how much do image features differ between frames?
int CaptionerProbe(const Args& args) {
  ArgParser p("captioner probe", "Prints the spread of image features across frames (diagnostic).");
  p.AddString("model", "runs/captioner", "model folder");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  auto cap = captioner_service::FlorenceCaptioner::Load(p.GetString("model"));
  if (!cap.ok()) return Fail(cap.status());
  captioner_service::FrameCollectionOptions fo;
  fo.split = env::Split::kValidUnseen;
  fo.max_games = 10;
  fo.max_frames = 16;
  auto frames = captioner_service::CollectFrames(fo);
  std::vector<const captioner_service::Image*> imgs;
  for (auto& f : *frames) imgs.push_back(&f.image);
  auto px = captioner_service::PreprocessImages(imgs, (*cap)->processor());
  torch::NoGradGuard ng;
  std::vector<models::DaViTFeatures> stages;
  auto tokens = (*cap)->model().EncodeImage(*px, &stages);
  for (size_t s = 0; s < stages.size(); ++s) {
    auto t = stages[s].tokens;
    std::cout << "stage " << s << " " << t.sizes() << " mean|x| " << t.abs().mean().item<double>()
              << " std over images " << t.std(0).mean().item<double>() << "\n";
  }
  std::cout << "projected " << tokens.sizes() << " mean|x| " << tokens.abs().mean().item<double>()
            << " std over images " << tokens.std(0).mean().item<double>() << " std over tokens "
            << tokens.std(1).mean().item<double>() << "\n";
  std::cout << "pixels std over images " << px->std(0).mean().item<double>() << "\n";
  return 0;
}
}  // namespace viper::cli
