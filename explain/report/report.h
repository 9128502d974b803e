// The report of one explained episode, for a person analysing the agent's decisions: a JSON file
// with every number (no pixels) and a self-contained HTML page (images inline as PNG data URIs, no
// external files, fonts or scripts) with one card per step: frame, concept and baseline heatmaps,
// the caption shaded by word attribution, the candidate actions, the concept scores and a verdict.
#pragma once

#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "explain/localisation/explanation.h"
#include "nlohmann/json.hpp"

namespace viper::explain {

// Everything except pixels: the episode header fields and, per step, caption, ground truth, words
// with scores and byte ranges, candidates with probabilities, the chosen action, the concepts
// (word, score, regions as {box [x,y,w,h], peak [x,y], mass}, completeness gap, delta, truth
// {visible, boxes}, pointing hit, iou), the baseline regions, verdict + reason and feedback.
nlohmann::json EpisodeToJson(const ExplainedEpisode& episode);

// One self-contained HTML page. Every text is HTML-escaped. Errors only when a PNG cannot be
// encoded.
absl::StatusOr<std::string> RenderHtml(const ExplainedEpisode& episode);

// Writes DIR/report.html and DIR/report.json (creating DIR and its parents, replacing each file
// atomically); errors name the path.
absl::Status WriteReport(const ExplainedEpisode& episode, const std::string& dir);

}  // namespace viper::explain
