// What `viper explain` finds for one played episode: per step, the description words ranked by
// their integrated-gradient attribution to the chosen action, the key concepts localised in the
// frame through the captioner, the baseline saliency of the action, and a verdict.
// Plain data (OpenCV images, no torch), shared by the attribution code, the report and the eval.
#pragma once

#include <string>
#include <vector>

#include "opencv2/core.hpp"

namespace viper::explain {

// A region extracted from a heatmap: watershed-refined mask, its box, the heatmap's peak inside.
struct Region {
  cv::Mat mask;     // CV_8UC1 frame-sized, 255 inside
  cv::Rect box;     // bounding box of `mask` in frame pixels
  cv::Point peak;   // arg-max of the heatmap inside the region
  double mass = 0;  // share of the heatmap's total inside the mask, in [0, 1]
};

// One description word (sub-word pieces merged) and its attribution to log pi(chosen action).
struct WordAttribution {
  std::string word;
  size_t begin = 0, end = 0;  // byte range in the description
  double score = 0;           // signed: sum over its pieces and the embedding dimension
};

struct CandidateProbability {
  std::string action;
  double probability = 0;
};

// The renderer's truth for a concept that is a visible object (for scoring the localisation).
struct ConceptTruth {
  bool visible = false;         // an entity of this type is drawn in the frame
  std::vector<cv::Rect> boxes;  // every drawn entity of the type
  cv::Mat mask;                 // union of their visible masks (CV_8UC1, 255 inside), may be empty
};

struct ConceptLocalisation {
  std::string concept_word;     // as it appears in the caption, e.g. "apple"
  double word_score = 0;        // its attribution to the action
  cv::Mat heatmap;              // CV_32FC1 frame-sized, >= 0, max 1 (|IG| summed over channels)
  std::vector<Region> regions;  // top components refined by watershed, best first
  double completeness_gap = 0;  // sum(attr) - (F(x) - F(x')) of the concept -> pixels IG
  double delta = 0;             // F(x) - F(x')
  ConceptTruth truth;
  // Scores against `truth` (only when truth.visible): the heatmap peak lies in a true box /
  // the best IoU of regions[0].box with any true box.
  bool pointing_hit = false;
  double iou = 0;
  // The same scores for the baseline heatmap of the step (ExplainedStep::baseline_*).
  bool baseline_pointing_hit = false;
  double baseline_iou = 0;
};

enum class Verdict { kNeither, kPerceptionError, kReasoningError };
const char* VerdictName(Verdict v);  // "neither", "perception error", "reasoning error"

struct ExplainedStep {
  int step = 0;
  cv::Mat frame;                       // CV_8UC3 RGB as the agent saw it
  std::string caption;                 // the description the policy read
  std::string ground_truth;            // the renderer's description of the same frame
  std::vector<WordAttribution> words;  // in caption order
  double words_completeness_gap = 0, words_delta = 0;  // of the action -> words IG
  std::vector<CandidateProbability> candidates;        // admissible actions with pi
  int chosen = 0;                                      // index into candidates
  std::vector<ConceptLocalisation> concepts;           // key concepts, strongest first
  // The "VLM agent" view: image gradient of the action without the text step.
  cv::Mat baseline_heatmap;  // CV_32FC1 frame-sized, max 1 (empty when not computed)
  std::vector<Region> baseline_regions;
  Verdict verdict = Verdict::kNeither;
  std::string verdict_reason;  // e.g. "goal object \"egg\" is visible but not in the caption"
  std::string feedback;        // the environment's text after the action
  bool won = false;            // the episode was won at this step
};

struct ExplainedEpisode {
  std::string split;
  int game = 0;
  std::string goal;
  std::string task_type;
  bool won = false;
  std::string policy;     // checkpoint folder
  std::string captioner;  // captioner model id
  int ig_steps = 0;
  std::string ig_method;  // "gausslegendre", "riemann_trapezoid", ...
  std::vector<ExplainedStep> steps;
};

}  // namespace viper::explain
