#include "explain/explainer.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "common/status_macros.h"
#include "env/catalog.h"
#include "env/expert.h"
#include "env/household_env.h"
#include "env/renderer.h"
#include "explain/concepts.h"
#include "explain/pixel_attribution.h"
#include "explain/word_attribution.h"

namespace viper::explain {

namespace {

captioner_service::Image ImageOf(const cv::Mat& rgb) {
  captioner_service::Image image;
  image.width = rgb.cols;
  image.height = rgb.rows;
  image.rgb.assign(reinterpret_cast<const char*>(rgb.data), rgb.total() * rgb.elemSize());
  return image;
}

// The natural names the goal is about: the object and its destination receptacle or lamp.
std::vector<std::string> GoalTypes(const env::Game& game) {
  const env::Catalog& cat = env::Catalog::Get();
  std::vector<std::string> types;
  if (game.task.object_type >= 0) types.push_back(cat.object(game.task.object_type).natural);
  if (game.task.receptacle_type >= 0)
    types.push_back(cat.receptacle(game.task.receptacle_type).natural);
  if (game.task.type == env::TaskType::kLookInLight) {
    types.push_back(game.task.lamp == env::LampType::kDeskLamp ? "desk lamp" : "floor lamp");
  }
  return types;
}

bool SameCommand(absl::string_view a, absl::string_view b) {
  return absl::AsciiStrToLower(absl::StripAsciiWhitespace(a)) ==
         absl::AsciiStrToLower(absl::StripAsciiWhitespace(b));
}

// Perception error: a goal-relevant object drawn but not described, or described but not drawn.
// Reasoning error: the caption has a goal-relevant object right and the action still differs
// from the expert's. Otherwise neither (e.g. exploring with nothing relevant in view).
void Judge(const env::Frame& frame, const std::vector<ConceptMention>& mentions,
           const std::vector<std::string>& goal_types, const std::string& chosen,
           const std::string& expert_action, ExplainedStep* step) {
  if (SameCommand(chosen, expert_action)) {
    step->verdict = Verdict::kNeither;
    step->verdict_reason = absl::StrCat("the action is the expert's (\"", expert_action, "\")");
    return;
  }
  std::vector<std::string> missing, invented, seen;
  for (const std::string& t : goal_types) {
    const bool drawn = TruthOf(frame, t).visible;
    const bool said = std::any_of(mentions.begin(), mentions.end(),
                                  [&](const ConceptMention& m) { return m.type == t; });
    if (drawn && !said) missing.push_back(t);
    if (said && !drawn) invented.push_back(t);
    if (said && drawn) seen.push_back(t);
  }
  if (!missing.empty() || !invented.empty()) {
    step->verdict = Verdict::kPerceptionError;
    std::vector<std::string> parts;
    if (!missing.empty())
      parts.push_back(absl::StrCat("\"", absl::StrJoin(missing, "\", \""),
                                   "\" visible but not in the caption"));
    if (!invented.empty())
      parts.push_back(absl::StrCat("\"", absl::StrJoin(invented, "\", \""),
                                   "\" in the caption but not visible"));
    step->verdict_reason =
        absl::StrCat(absl::StrJoin(parts, "; "), " (expert: \"", expert_action, "\")");
  } else if (!seen.empty()) {
    step->verdict = Verdict::kReasoningError;
    step->verdict_reason = absl::StrCat(
        "\"", absl::StrJoin(seen, "\", \""),
        "\" correctly described, yet the action is not the expert's \"", expert_action, "\"");
  } else {
    step->verdict = Verdict::kNeither;
    step->verdict_reason =
        absl::StrCat("no goal object in view; the expert would \"", expert_action, "\"");
  }
}

// Scores a heatmap's peak and best region against a concept's truth.
void ScoreAgainst(const cv::Mat& heatmap, const std::vector<Region>& regions,
                  const ConceptTruth& truth, bool* hit, double* iou) {
  *hit = false;
  *iou = 0;
  if (!truth.visible || heatmap.empty()) return;
  *hit = PointingHit(heatmap, truth.boxes);
  if (!regions.empty()) {
    for (const cv::Rect& b : truth.boxes) *iou = std::max(*iou, BoxIoU(regions[0].box, b));
  }
}

}  // namespace

Explainer::Explainer(const agent::Policy* policy, captioner_service::FlorenceCaptioner* captioner,
                     ExplainOptions options)
    : policy_(policy), captioner_(captioner), options_(std::move(options)) {}

absl::Status Explainer::ExplainConcepts(const env::Frame& frame, const agent::Decision& decision,
                                        int chosen, ExplainedStep* step) {
  const captioner_service::Image image = ImageOf(frame.rgb);
  const cv::Size size = frame.rgb.size();
  const std::vector<ConceptMention> mentions = FindConcepts(step->caption);
  // A concept's strength: the largest |attribution| of its words.
  std::vector<std::pair<double, const ConceptMention*>> ranked;
  for (const ConceptMention& m : mentions) {
    double s = 0, strength = 0;
    for (int w = m.first_word; w < m.first_word + m.num_words; ++w) {
      s += step->words[w].score;
      strength = std::max(strength, std::abs(step->words[w].score));
    }
    ranked.push_back({strength, &m});
  }
  std::stable_sort(ranked.begin(), ranked.end(),
                   [](const auto& a, const auto& b) { return a.first > b.first; });
  ConceptMention forced;
  if (!options_.concept_phrase.empty()) {
    ranked.clear();
    absl::StatusOr<ByteSpan> span = FindPhrase(step->caption, options_.concept_phrase);
    if (span.ok()) {
      const std::vector<ByteSpan> words = SplitWords(step->caption);
      forced.span = *span;
      forced.type = absl::AsciiStrToLower(options_.concept_phrase);
      for (const ConceptMention& m : mentions) {
        if (m.span.begin == span->begin) forced = m;  // a known type: its count and truth
      }
      for (size_t w = 0; w < words.size(); ++w) {
        if (words[w].begin == span->begin) forced.first_word = static_cast<int>(w);
        if (words[w].end == span->end)
          forced.num_words = static_cast<int>(w) - forced.first_word + 1;
      }
      ranked.push_back({0, &forced});
    }
  }
  std::vector<std::string> done_types;
  for (const auto& [strength, m] : ranked) {
    if (static_cast<int>(step->concepts.size()) >= options_.key_concepts) break;
    if (std::find(done_types.begin(), done_types.end(), m->type) != done_types.end()) continue;
    done_types.push_back(m->type);
    ConceptLocalisation c;
    c.concept_word = step->caption.substr(m->span.begin, m->span.end - m->span.begin);
    while (!c.concept_word.empty() &&
           absl::ascii_ispunct(static_cast<unsigned char>(c.concept_word.back()))) {
      c.concept_word.pop_back();  // "bed," is shown as "bed" (the span keeps the comma's token)
    }
    for (int w = m->first_word; w < m->first_word + m->num_words; ++w)
      c.word_score += step->words[w].score;
    VIPER_ASSIGN_OR_RETURN(PixelAttribution pa,
                           AttributeCaptionSpanToPixels(*captioner_, image, options_.caption.task,
                                                        step->caption, m->span, options_.ig));
    c.completeness_gap = pa.ig.completeness_gap;
    c.delta = pa.ig.delta();
    c.heatmap = ResizeHeatmap(pa.heatmap, size);
    LocaliseOptions lo = options_.localise;
    lo.num_regions = std::max(1, m->count);
    VIPER_ASSIGN_OR_RETURN(c.regions, LocaliseRegions(c.heatmap, frame.rgb, lo));
    c.truth = TruthOf(frame, m->type);
    ScoreAgainst(c.heatmap, c.regions, c.truth, &c.pointing_hit, &c.iou);
    step->concepts.push_back(std::move(c));
  }
  if (options_.baseline) {
    VIPER_ASSIGN_OR_RETURN(cv::Mat g, ActionPixelGradient(*captioner_, image, options_.caption.task,
                                                          *policy_, decision, chosen));
    step->baseline_heatmap = ResizeHeatmap(g, size);
    LocaliseOptions lo = options_.localise;
    lo.num_regions = 1;
    VIPER_ASSIGN_OR_RETURN(step->baseline_regions,
                           LocaliseRegions(step->baseline_heatmap, frame.rgb, lo));
    for (ConceptLocalisation& c : step->concepts) {
      ScoreAgainst(step->baseline_heatmap, step->baseline_regions, c.truth,
                   &c.baseline_pointing_hit, &c.baseline_iou);
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<ExplainedEpisode> Explainer::Explain(env::Split split, int game_index) {
  VIPER_RETURN_IF_ERROR(options_.env.Validate());
  VIPER_ASSIGN_OR_RETURN(env::GameSet set, env::GameSet::Create(split, options_.env.seed));
  if (game_index < 0 || game_index >= set.size()) {
    return absl::InvalidArgumentError(
        absl::StrCat("game ", game_index, " is out of range for split ", env::SplitName(split),
                     " (0..", set.size() - 1, ")"));
  }
  VIPER_ASSIGN_OR_RETURN(env::Game game, set.Generate(game_index));
  env::HouseholdEnv household(options_.env);
  const std::string welcome = household.Reset(game);
  VIPER_ASSIGN_OR_RETURN(env::Expert expert,
                         env::Expert::Create(welcome, options_.env.data_version));
  const env::Renderer renderer(options_.env.image_size);

  ExplainedEpisode episode;
  episode.split = std::string(env::SplitName(split));
  episode.game = game_index;
  episode.goal = household.goal();
  episode.task_type = std::string(env::TaskTypeName(game.task.type));
  episode.captioner = captioner_->model_id();
  episode.ig_steps = options_.ig.n_steps;
  episode.ig_method = models::IgMethodName(options_.ig.method);
  const std::vector<std::string> goal_types = GoalTypes(game);
  const int cap = options_.max_steps > 0 ? options_.max_steps : options_.env.episode_cap;
  std::vector<std::string> history;
  while (!household.done() && static_cast<int>(history.size()) < cap) {
    ExplainedStep step;
    step.step = static_cast<int>(history.size());
    env::Frame frame = renderer.Render(household);
    step.frame = frame.rgb.clone();
    step.ground_truth = frame.description;
    const captioner_service::Image image = ImageOf(frame.rgb);
    VIPER_ASSIGN_OR_RETURN(std::vector<std::string> captions,
                           captioner_->Caption({&image}, options_.caption));
    step.caption = captions.at(0);
    agent::Decision decision{household.goal(), step.caption, history,
                             household.AdmissibleCommands()};
    if (step.caption.empty())
      return absl::InternalError(
          absl::StrCat("step ", step.step, ": the captioner returned an empty caption"));
    VIPER_ASSIGN_OR_RETURN(models::ScoringOutput scored, policy_->Score({decision}));
    const int chosen = static_cast<int>(scored.log_probs[0].argmax().item<int64_t>());
    VIPER_ASSIGN_OR_RETURN(ActionAttribution words,
                           AttributeActionToWords(*policy_, decision, chosen, options_.ig));
    step.words = std::move(words.words);
    step.candidates = std::move(words.candidates);
    step.chosen = chosen;
    step.words_completeness_gap = words.ig.completeness_gap;
    step.words_delta = words.ig.delta();
    VIPER_RETURN_IF_ERROR(ExplainConcepts(frame, decision, chosen, &step));
    const std::string command = decision.candidates[chosen];
    Judge(frame, FindConcepts(step.caption), goal_types, command, expert.NextAction(), &step);
    const env::StepResult result = household.Step(command);
    step.feedback = *result.observation;
    step.won = result.won;
    expert.Observe(command, step.feedback);
    history.push_back(command);
    if (options_.progress) {
      options_.progress(absl::StrFormat("explain: %s game %d step %d \"%s\" -> %s (%s)",
                                        episode.split, game_index, step.step, command,
                                        result.won ? "won" : "…", VerdictName(step.verdict)));
    }
    episode.steps.push_back(std::move(step));
  }
  episode.won = household.won();
  if (!options_.concept_phrase.empty() &&
      std::none_of(episode.steps.begin(), episode.steps.end(),
                   [](const ExplainedStep& st) { return !st.concepts.empty(); })) {
    return absl::NotFoundError(absl::StrCat(
        "concept \"", options_.concept_phrase, "\" is not in any of the ", episode.steps.size(),
        " captions of ", episode.split, " game ", game_index,
        episode.steps.empty() ? "" : absl::StrCat(" (first: \"", episode.steps[0].caption, "\")")));
  }
  return episode;
}

ExplainScores ScoreExplanations(const std::vector<ExplainedEpisode>& episodes) {
  ExplainScores s;
  double words_gap_sum = 0, pixels_gap_sum = 0;
  std::vector<double> words_gaps, pixels_gaps;
  for (const ExplainedEpisode& e : episodes) {
    ++s.episodes;
    s.wins += e.won ? 1 : 0;
    for (const ExplainedStep& st : e.steps) {
      ++s.steps;
      const double wg =
          st.words_delta == 0 ? 0 : std::abs(st.words_completeness_gap) / std::abs(st.words_delta);
      words_gap_sum += wg;
      words_gaps.push_back(wg);
      s.max_words_relative_gap = std::max(s.max_words_relative_gap, wg);
      s.perception_errors += st.verdict == Verdict::kPerceptionError;
      s.reasoning_errors += st.verdict == Verdict::kReasoningError;
      for (const ConceptLocalisation& c : st.concepts) {
        ++s.concepts;
        const double pg = c.delta == 0 ? 0 : std::abs(c.completeness_gap) / std::abs(c.delta);
        pixels_gap_sum += pg;
        pixels_gaps.push_back(pg);
        s.max_pixels_relative_gap = std::max(s.max_pixels_relative_gap, pg);
        if (!c.truth.visible) continue;
        ++s.visible_concepts;
        s.pointing += c.pointing_hit;
        s.iou += c.iou;
        s.baseline_pointing += c.baseline_pointing_hit;
        s.baseline_iou += c.baseline_iou;
      }
    }
  }
  if (s.visible_concepts > 0) {
    s.pointing /= s.visible_concepts;
    s.iou /= s.visible_concepts;
    s.baseline_pointing /= s.visible_concepts;
    s.baseline_iou /= s.visible_concepts;
  }
  auto median = [](std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    return v[v.size() / 2];
  };
  auto within = [](const std::vector<double>& v) {
    return v.empty() ? 0.0
                     : static_cast<double>(
                           std::count_if(v.begin(), v.end(), [](double g) { return g <= 0.01; })) /
                           v.size();
  };
  s.median_words_relative_gap = median(words_gaps);
  s.median_pixels_relative_gap = median(pixels_gaps);
  s.words_within_1pct = within(words_gaps);
  s.pixels_within_1pct = within(pixels_gaps);
  if (s.steps > 0) s.mean_words_relative_gap = words_gap_sum / s.steps;
  if (s.concepts > 0) s.mean_pixels_relative_gap = pixels_gap_sum / s.concepts;
  return s;
}

nlohmann::json ExplainScores::ToJson() const {
  return {{"episodes", episodes},
          {"steps", steps},
          {"wins", wins},
          {"concepts", concepts},
          {"visible_concepts", visible_concepts},
          {"text_path", {{"pointing_accuracy", pointing}, {"mean_iou", iou}}},
          {"baseline_action_gradient",
           {{"pointing_accuracy", baseline_pointing}, {"mean_iou", baseline_iou}}},
          {"words_relative_gap",
           {{"max", max_words_relative_gap},
            {"mean", mean_words_relative_gap},
            {"median", median_words_relative_gap},
            {"share_within_1pct", words_within_1pct}}},
          {"pixels_relative_gap",
           {{"max", max_pixels_relative_gap},
            {"mean", mean_pixels_relative_gap},
            {"median", median_pixels_relative_gap},
            {"share_within_1pct", pixels_within_1pct}}},
          {"perception_errors", perception_errors},
          {"reasoning_errors", reasoning_errors}};
}

}  // namespace viper::explain
