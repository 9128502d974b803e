#include "explain/report/report.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <numeric>
#include <system_error>
#include <vector>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "common/file_io.h"
#include "env/renderer.h"
#include "explain/localisation/localisation.h"
#include "opencv2/imgproc.hpp"

namespace viper::explain {

const char* VerdictName(Verdict v) {
  switch (v) {
    case Verdict::kNeither:
      return "neither";
    case Verdict::kPerceptionError:
      return "perception error";
    case Verdict::kReasoningError:
      return "reasoning error";
  }
  return "unknown";
}

namespace {

// ---------------------------------------------------------------------------------------------
// JSON

nlohmann::json BoxJson(const cv::Rect& r) { return {r.x, r.y, r.width, r.height}; }

nlohmann::json RegionsJson(const std::vector<Region>& regions) {
  nlohmann::json out = nlohmann::json::array();
  for (const Region& r : regions) {
    out.push_back({{"box", BoxJson(r.box)}, {"peak", {r.peak.x, r.peak.y}}, {"mass", r.mass}});
  }
  return out;
}

nlohmann::json ConceptJson(const ConceptLocalisation& c) {
  nlohmann::json truth_boxes = nlohmann::json::array();
  for (const cv::Rect& b : c.truth.boxes) truth_boxes.push_back(BoxJson(b));
  return {{"word", c.concept_word},
          {"score", c.word_score},
          {"regions", RegionsJson(c.regions)},
          {"completeness_gap", c.completeness_gap},
          {"delta", c.delta},
          {"truth", {{"visible", c.truth.visible}, {"boxes", truth_boxes}}},
          {"pointing_hit", c.pointing_hit},
          {"iou", c.iou},
          {"baseline_pointing_hit", c.baseline_pointing_hit},
          {"baseline_iou", c.baseline_iou}};
}

nlohmann::json StepJson(const ExplainedStep& s) {
  nlohmann::json words = nlohmann::json::array();
  for (const WordAttribution& w : s.words) {
    words.push_back({{"word", w.word}, {"begin", w.begin}, {"end", w.end}, {"score", w.score}});
  }
  nlohmann::json candidates = nlohmann::json::array();
  for (const CandidateProbability& c : s.candidates) {
    candidates.push_back({{"action", c.action}, {"probability", c.probability}});
  }
  nlohmann::json concepts = nlohmann::json::array();
  for (const ConceptLocalisation& c : s.concepts) concepts.push_back(ConceptJson(c));
  const bool chosen_ok = s.chosen >= 0 && static_cast<size_t>(s.chosen) < s.candidates.size();
  return {{"step", s.step},
          {"caption", s.caption},
          {"ground_truth", s.ground_truth},
          {"words", words},
          {"words_completeness_gap", s.words_completeness_gap},
          {"words_delta", s.words_delta},
          {"candidates", candidates},
          {"chosen", s.chosen},
          {"chosen_action", chosen_ok ? s.candidates[s.chosen].action : std::string()},
          {"concepts", concepts},
          {"has_baseline", !s.baseline_heatmap.empty()},
          {"baseline_regions", RegionsJson(s.baseline_regions)},
          {"verdict", VerdictName(s.verdict)},
          {"verdict_reason", s.verdict_reason},
          {"feedback", s.feedback},
          {"won", s.won}};
}

// ---------------------------------------------------------------------------------------------
// Text helpers

std::string Esc(absl::string_view text) {
  std::string out;
  out.reserve(text.size() + text.size() / 8);
  for (char c : text) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      case '\'':
        out += "&#39;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

std::string Fmt(const char* format, double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), format, v);
  return buf;
}

// Attribution values span orders of magnitude: three significant digits, always signed.
std::string Score(double v) { return Fmt("%+.3g", v); }
std::string Percent(double p) { return Fmt("%.1f%%", 100.0 * p); }

const char* VerdictClass(Verdict v) {
  switch (v) {
    case Verdict::kNeither:
      return "v-neither";
    case Verdict::kPerceptionError:
      return "v-perception";
    case Verdict::kReasoningError:
      return "v-reasoning";
  }
  return "v-neither";
}

// ---------------------------------------------------------------------------------------------
// Pictures

constexpr int kDisplayPx = 240;
const cv::Scalar kRegionColour(34, 197, 94);     // green (RGB)
const cv::Scalar kTruthColour(255, 255, 255);    // white
const cv::Scalar kBaselineColour(249, 115, 22);  // orange

cv::Mat ToRgb8(const cv::Mat& frame) {
  cv::Mat m = frame;
  if (m.depth() != CV_8U) {
    double lo = 0, hi = 0;
    cv::minMaxLoc(m.reshape(1), &lo, &hi);
    m.convertTo(m, CV_8U, hi <= 1.0 ? 255.0 : 1.0);
  }
  cv::Mat out;
  if (m.channels() == 1) {
    cv::cvtColor(m, out, cv::COLOR_GRAY2RGB);
  } else if (m.channels() == 4) {
    cv::cvtColor(m, out, cv::COLOR_RGBA2RGB);
  } else {
    out = m.clone();
  }
  return out;
}

// Integer upscale so that small frames are shown near kDisplayPx with thin, crisp boxes.
int UpscaleFactor(const cv::Mat& rgb) {
  const int side = std::max(rgb.cols, rgb.rows);
  return side <= 0 ? 1 : std::max(1, kDisplayPx / side);
}

cv::Rect Scaled(const cv::Rect& r, int k) { return {r.x * k, r.y * k, r.width * k, r.height * k}; }

void DrawDashedBox(cv::Mat& img, const cv::Rect& box, const cv::Scalar& colour) {
  if (box.width <= 0 || box.height <= 0) return;
  constexpr int kOn = 5, kOff = 4;
  const int x0 = box.x, y0 = box.y, x1 = box.x + box.width - 1, y1 = box.y + box.height - 1;
  for (int x = x0; x <= x1; x += kOn + kOff) {
    const int xe = std::min(x + kOn - 1, x1);
    cv::line(img, {x, y0}, {xe, y0}, colour, 1);
    cv::line(img, {x, y1}, {xe, y1}, colour, 1);
  }
  for (int y = y0; y <= y1; y += kOn + kOff) {
    const int ye = std::min(y + kOn - 1, y1);
    cv::line(img, {x0, y}, {x0, ye}, colour, 1);
    cv::line(img, {x1, y}, {x1, ye}, colour, 1);
  }
}

cv::Mat Upscaled(const cv::Mat& rgb, int k) {
  if (k == 1) return rgb.clone();
  cv::Mat out;
  cv::resize(rgb, out, cv::Size(), k, k, cv::INTER_CUBIC);
  return out;
}

// Regions in the upscaled picture's pixels (masks by nearest neighbour).
std::vector<Region> ScaledRegions(const std::vector<Region>& regions, int k) {
  std::vector<Region> out = regions;
  if (k == 1) return out;
  for (Region& r : out) {
    if (!r.mask.empty()) cv::resize(r.mask, r.mask, cv::Size(), k, k, cv::INTER_NEAREST);
    r.box = Scaled(r.box, k);
    r.peak *= k;
  }
  return out;
}

// The heatmap over the frame, upscaled, with `regions` (box and mask outline) in `colour` and
// the true boxes dashed white.
cv::Mat HeatmapPicture(const cv::Mat& rgb, const cv::Mat& heatmap,
                       const std::vector<Region>& regions, const cv::Scalar& colour,
                       const std::vector<cv::Rect>& truth_boxes) {
  const int k = UpscaleFactor(rgb);
  cv::Mat img = Upscaled(OverlayHeatmap(rgb, heatmap, 0.75), k);
  for (const cv::Rect& b : truth_boxes) DrawDashedBox(img, Scaled(b, k), kTruthColour);
  return DrawRegions(img, ScaledRegions(regions, k), colour, 2);
}

absl::StatusOr<std::string> Figure(const cv::Mat& rgb, absl::string_view alt,
                                   absl::string_view caption_html) {
  absl::StatusOr<std::string> png = viper::env::EncodePng(rgb);
  if (!png.ok()) return png.status();
  return absl::StrCat("<figure><img src=\"data:image/png;base64,", absl::Base64Escape(*png),
                      "\" alt=\"", Esc(alt), "\"><figcaption>", caption_html,
                      "</figcaption></figure>");
}

// ---------------------------------------------------------------------------------------------
// HTML pieces

constexpr const char* kCss = R"css(
*{box-sizing:border-box}
body{margin:0;background:#f6f7f9;color:#1f2328;font:14px/1.45 -apple-system,BlinkMacSystemFont,
"Segoe UI",Roboto,"Helvetica Neue",Arial,sans-serif}
main{max-width:1100px;margin:0 auto;padding:24px 16px 48px}
.muted{color:#6b7280}
.label{display:inline-block;margin-right:8px;color:#6b7280;font-size:12px;text-transform:uppercase;
letter-spacing:.04em}
header.top{background:#fff;border:1px solid #e3e6ea;border-radius:10px;padding:18px 20px;
margin-bottom:18px}
.kicker{color:#6b7280;font-size:12px;text-transform:uppercase;letter-spacing:.06em}
h1{font-size:22px;margin:4px 0 10px;font-weight:600}
.badges{display:flex;flex-wrap:wrap;gap:6px;margin-bottom:12px}
.badge{display:inline-block;padding:2px 9px;border-radius:999px;font-size:12px;font-weight:600;
border:1px solid transparent;white-space:nowrap}
.b-plain{background:#eef1f4;color:#374151;border-color:#e0e4e8}
.b-won{background:#dcfce7;color:#166534;border-color:#bbf7d0}
.b-lost{background:#fee2e2;color:#991b1b;border-color:#fecaca}
.v-neither{background:#e5e7eb;color:#374151;border-color:#d1d5db}
.v-perception{background:#fef3c7;color:#92400e;border-color:#fde68a}
.v-reasoning{background:#fee2e2;color:#b91c1c;border-color:#fecaca}
dl.meta{display:grid;grid-template-columns:max-content 1fr;gap:3px 14px;margin:0 0 12px}
dl.meta dt{color:#6b7280}
dl.meta dd{margin:0;word-break:break-all}
.legend{display:flex;flex-wrap:wrap;gap:6px 22px;font-size:13px;border-top:1px solid #eef0f2;
padding-top:10px}
.sw{display:inline-block;width:14px;height:14px;border-radius:3px;vertical-align:-2px;
margin-right:2px}
.ramp{display:inline-block;width:70px;height:12px;border-radius:3px;vertical-align:-1px;
background:linear-gradient(90deg,#00008f,#0000ff,#00ffff,#ffff00,#ff0000,#800000)}
.bx{display:inline-block;width:16px;height:11px;vertical-align:-1px;margin-right:3px;
background:#64748b}
nav.steps{display:flex;flex-wrap:wrap;align-items:center;gap:4px;margin-top:10px;font-size:12px}
nav.steps a{text-decoration:none;font-size:12px;padding:1px 7px;border-radius:5px;
border:1px solid transparent}
section.card{background:#fff;border:1px solid #e3e6ea;border-radius:10px;margin-bottom:16px;
overflow:hidden}
.card-head{display:flex;align-items:center;gap:10px;padding:10px 16px;border-bottom:1px solid #eef0f2;
background:#fbfbfc}
.card-head h2{font-size:15px;margin:0;font-weight:600}
.card-head .act{font-family:ui-monospace,SFMono-Regular,Menlo,Consolas,monospace;font-size:13px}
.card-head .sp{flex:1}
.card-body{display:grid;grid-template-columns:492px 1fr;gap:18px;padding:14px 16px}
.pics{display:flex;flex-wrap:wrap;gap:12px;align-content:flex-start}
figure{margin:0;width:240px}
figure img{display:block;width:240px;height:auto;border-radius:4px;border:1px solid #e3e6ea;
image-rendering:auto}
figcaption{font-size:12px;color:#6b7280;margin-top:3px}
.nopic{width:240px;height:240px;display:flex;align-items:center;justify-content:center;
border:1px dashed #cbd2d9;border-radius:4px;color:#9ca3af}
.info>div{margin-bottom:12px}
.info h3{font-size:12px;color:#6b7280;text-transform:uppercase;letter-spacing:.04em;
margin:0 0 4px;font-weight:600}
.caption{font-size:16px;line-height:1.9}
.caption .w{padding:1px 2px;border-radius:3px}
.gt{color:#6b7280;font-size:13px}
.top-words{display:flex;flex-wrap:wrap;gap:4px;font-size:12px}
.top-words span{padding:0 6px;border-radius:4px;border:1px solid #e5e7eb}
.cands{font-size:13px}
.cand{display:grid;grid-template-columns:1fr 130px 48px;gap:8px;align-items:center;
padding:1px 4px;border-radius:4px}
.cand .name{font-family:ui-monospace,SFMono-Regular,Menlo,Consolas,monospace;font-size:12px;
overflow:hidden;text-overflow:ellipsis;white-space:nowrap}
.cand .bar{height:8px;background:#eef1f4;border-radius:4px;overflow:hidden}
.cand .bar span{display:block;height:100%;background:#9ca3af}
.cand .p{text-align:right;font-variant-numeric:tabular-nums;color:#4b5563}
.cand.chosen{background:#eff6ff;font-weight:600}
.cand.chosen .bar span{background:#2563eb}
.cand.chosen .p{color:#1d4ed8}
details summary{cursor:pointer;color:#6b7280;font-size:12px;margin-top:2px}
table{border-collapse:collapse;width:100%;font-size:13px}
th{text-align:left;font-weight:600;color:#6b7280;font-size:12px;border-bottom:1px solid #e5e7eb;
padding:3px 6px}
td{padding:3px 6px;border-bottom:1px solid #f1f3f5;font-variant-numeric:tabular-nums}
.hit{color:#15803d;font-weight:600}
.miss{color:#b91c1c;font-weight:600}
.gaps{font-size:12px;color:#4b5563}
.verdict .reason{margin-left:8px}
.feedback{background:#f8fafc;border-left:3px solid #cbd5e1;padding:6px 10px;color:#374151;
font-size:13px;white-space:pre-wrap}
@media (max-width:900px){.card-body{grid-template-columns:1fr}}
)css";

// Background for an attribution: green for positive, red for negative, alpha ∝ |s| / max |s|.
std::string Shade(double score, double max_abs) {
  const double a = max_abs > 0 ? 0.7 * std::min(1.0, std::abs(score) / max_abs) : 0.0;
  if (!(a > 0.005)) return "";
  return absl::StrCat("background:rgba(", score >= 0 ? "22,163,74," : "220,38,38,", Fmt("%.2f", a),
                      ")");
}

double MaxAbsScore(const std::vector<WordAttribution>& words) {
  double m = 0;
  for (const WordAttribution& w : words) {
    if (std::isfinite(w.score)) m = std::max(m, std::abs(w.score));
  }
  return m;
}

std::string WordSpan(const WordAttribution& w, absl::string_view text, double max_abs) {
  return absl::StrCat("<span class=\"w\" style=\"", Shade(w.score, max_abs), "\" title=\"",
                      Esc(w.word), ": ", Score(w.score), "\">", Esc(text), "</span>");
}

// The caption with each word shaded; the text between words is kept as written. When the byte
// ranges do not describe the caption (unsorted, overlapping, out of range), the words alone.
std::string CaptionHtml(const ExplainedStep& s) {
  const double max_abs = MaxAbsScore(s.words);
  bool ranges_ok = !s.words.empty();
  size_t prev = 0;
  for (const WordAttribution& w : s.words) {
    if (w.begin < prev || w.end < w.begin || w.end > s.caption.size()) {
      ranges_ok = false;
      break;
    }
    prev = w.end;
  }
  std::string out;
  if (ranges_ok) {
    size_t pos = 0;
    for (const WordAttribution& w : s.words) {
      absl::StrAppend(&out, Esc(absl::string_view(s.caption).substr(pos, w.begin - pos)));
      absl::StrAppend(
          &out,
          WordSpan(w, absl::string_view(s.caption).substr(w.begin, w.end - w.begin), max_abs));
      pos = w.end;
    }
    absl::StrAppend(&out, Esc(absl::string_view(s.caption).substr(pos)));
  } else if (!s.words.empty()) {
    for (size_t i = 0; i < s.words.size(); ++i) {
      absl::StrAppend(&out, i ? " " : "", WordSpan(s.words[i], s.words[i].word, max_abs));
    }
  } else {
    out = Esc(s.caption);
  }
  return out;
}

std::string TopWordsHtml(const ExplainedStep& s) {
  std::vector<size_t> order(s.words.size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return std::abs(s.words[a].score) > std::abs(s.words[b].score);
  });
  const double max_abs = MaxAbsScore(s.words);
  std::string out = "<div class=\"top-words\">";
  for (size_t i = 0; i < order.size() && i < 6; ++i) {
    const WordAttribution& w = s.words[order[i]];
    absl::StrAppend(&out, "<span style=\"", Shade(w.score, max_abs), "\">", Esc(w.word), " ",
                    Score(w.score), "</span>");
  }
  absl::StrAppend(&out, "</div>");
  return out;
}

std::string CandidateRow(const CandidateProbability& c, bool chosen) {
  const double p = std::isfinite(c.probability) ? std::clamp(c.probability, 0.0, 1.0) : 0.0;
  return absl::StrCat("<div class=\"cand", chosen ? " chosen" : "", "\" title=\"", Esc(c.action),
                      ": ", Fmt("%.4f", c.probability), chosen ? " (chosen)" : "",
                      "\"><span class=\"name\">", chosen ? "&#9654; " : "", Esc(c.action),
                      "</span><span class=\"bar\"><span style=\"width:", Fmt("%.1f", 100.0 * p),
                      "%\"></span></span><span class=\"p\">", Percent(c.probability),
                      "</span></div>");
}

// Sorted by probability; the first few (and the chosen one) shown, the rest folded.
std::string CandidatesHtml(const ExplainedStep& s) {
  constexpr size_t kShown = 8;
  std::vector<size_t> order(s.candidates.size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return s.candidates[a].probability > s.candidates[b].probability;
  });
  std::string shown, rest;
  size_t n_rest = 0;
  for (size_t rank = 0; rank < order.size(); ++rank) {
    const size_t i = order[rank];
    const bool chosen = static_cast<int>(i) == s.chosen;
    if (rank < kShown || chosen) {
      absl::StrAppend(&shown, CandidateRow(s.candidates[i], chosen));
    } else {
      absl::StrAppend(&rest, CandidateRow(s.candidates[i], chosen));
      ++n_rest;
    }
  }
  std::string out = absl::StrCat("<div class=\"cands\">", shown);
  if (n_rest > 0) {
    absl::StrAppend(&out, "<details><summary>", n_rest, " more</summary>", rest, "</details>");
  }
  absl::StrAppend(&out, "</div>");
  return out;
}

std::string PointingCell(bool hit) {
  return hit ? "<span class=\"hit\">&#10003; hit</span>"
             : "<span class=\"miss\">&#10007; miss</span>";
}

// One row per concept: its attribution, the top region's share of the heatmap, and (when it is
// drawn in the frame) the pointing game and IoU of its heatmap, and of the baseline heatmap.
std::string ConceptsHtml(const ExplainedStep& s) {
  const bool baseline = !s.baseline_heatmap.empty();
  std::string out =
      "<table><tr><th>concept</th><th>attribution</th><th>region mass</th><th>pointing</th>"
      "<th>IoU</th>";
  if (baseline) absl::StrAppend(&out, "<th title=\"the baseline heatmap's scores\">baseline</th>");
  absl::StrAppend(&out, "</tr>");
  for (const ConceptLocalisation& c : s.concepts) {
    absl::StrAppend(
        &out, "<tr><td>", Esc(c.concept_word), "</td><td>", Score(c.word_score), "</td><td>",
        c.regions.empty() ? std::string("&mdash;") : Percent(c.regions[0].mass), "</td>");
    if (!c.truth.visible) {
      absl::StrAppend(&out, "<td colspan=\"", baseline ? 3 : 2,
                      "\" class=\"muted\">not drawn in the frame</td></tr>");
      continue;
    }
    absl::StrAppend(&out, "<td>", PointingCell(c.pointing_hit), "</td><td>", Fmt("%.2f", c.iou),
                    "</td>");
    if (baseline) {
      absl::StrAppend(&out, "<td>", PointingCell(c.baseline_pointing_hit), " ",
                      Fmt("%.2f", c.baseline_iou), "</td>");
    }
    absl::StrAppend(&out, "</tr>");
  }
  absl::StrAppend(&out, "</table>");
  return out;
}

std::string GapText(double gap, double delta) {
  std::string out = absl::StrCat("gap ", Score(gap), " of &Delta; ", Score(delta));
  if (delta != 0 && std::isfinite(delta)) {
    absl::StrAppend(&out, " (", Fmt("%.1f", 100.0 * std::abs(gap / delta)), "%)");
  }
  return out;
}

std::string GapsHtml(const ExplainedStep& s) {
  std::string out = absl::StrCat("<div class=\"gaps\">action &rarr; words: ",
                                 GapText(s.words_completeness_gap, s.words_delta));
  for (const ConceptLocalisation& c : s.concepts) {
    if (c.heatmap.empty()) continue;  // not localised: no concept -> pixels IG
    absl::StrAppend(&out, "<br>&ldquo;", Esc(c.concept_word),
                    "&rdquo; &rarr; pixels: ", GapText(c.completeness_gap, c.delta));
  }
  absl::StrAppend(&out, "</div>");
  return out;
}

absl::StatusOr<std::string> StepHtml(const ExplainedStep& s) {
  const bool chosen_ok = s.chosen >= 0 && static_cast<size_t>(s.chosen) < s.candidates.size();
  std::string out = absl::StrCat("<section class=\"card\" id=\"step-", s.step,
                                 "\"><div class=\"card-head\"><h2>Step ", s.step, "</h2>");
  if (chosen_ok) {
    absl::StrAppend(&out, "<span class=\"act\">&rarr; ", Esc(s.candidates[s.chosen].action),
                    "</span><span class=\"muted\">", Percent(s.candidates[s.chosen].probability),
                    "</span>");
  }
  absl::StrAppend(&out, "<span class=\"sp\"></span>");
  if (s.won) absl::StrAppend(&out, "<span class=\"badge b-won\">won</span>");
  absl::StrAppend(&out, "<span class=\"badge ", VerdictClass(s.verdict), "\">",
                  VerdictName(s.verdict), "</span></div><div class=\"card-body\">");

  // Left: the pictures.
  absl::StrAppend(&out, "<div class=\"pics\">");
  if (s.frame.empty()) {
    absl::StrAppend(&out, "<figure><div class=\"nopic\">no frame</div></figure>");
  } else {
    const cv::Mat rgb = ToRgb8(s.frame);
    absl::StatusOr<std::string> fig =
        Figure(rgb, absl::StrCat("frame of step ", s.step), "frame the captioner saw");
    if (!fig.ok()) return fig.status();
    absl::StrAppend(&out, *fig);
    if (!s.concepts.empty() && !s.concepts[0].heatmap.empty()) {
      const ConceptLocalisation& c = s.concepts[0];
      fig = Figure(HeatmapPicture(rgb, c.heatmap, c.regions, kRegionColour, c.truth.boxes),
                   absl::StrCat("heatmap of ", c.concept_word),
                   absl::StrCat("&ldquo;", Esc(c.concept_word),
                                "&rdquo; &rarr; pixels (through the captioner)"));
      if (!fig.ok()) return fig.status();
      absl::StrAppend(&out, *fig);
    }
    if (!s.baseline_heatmap.empty()) {
      // The true boxes of the top concept, to judge where the baseline looks.
      const std::vector<cv::Rect> truth =
          s.concepts.empty() ? std::vector<cv::Rect>() : s.concepts[0].truth.boxes;
      fig = Figure(
          HeatmapPicture(rgb, s.baseline_heatmap, s.baseline_regions, kBaselineColour, truth),
          "baseline heatmap", "baseline: action &rarr; pixels without text");
      if (!fig.ok()) return fig.status();
      absl::StrAppend(&out, *fig);
    }
  }
  absl::StrAppend(&out, "</div>");

  // Right: text and numbers.
  absl::StrAppend(&out, "<div class=\"info\"><div><h3>Caption the policy read</h3>",
                  "<div class=\"caption\">", CaptionHtml(s), "</div>");
  if (!s.ground_truth.empty()) {
    absl::StrAppend(&out, "<div class=\"gt\"><span class=\"label\">ground truth</span>",
                    Esc(s.ground_truth), "</div>");
  }
  absl::StrAppend(&out, "</div>");
  if (!s.words.empty()) {
    absl::StrAppend(&out, "<div><h3>Strongest words</h3>", TopWordsHtml(s), "</div>");
  }
  if (!s.candidates.empty()) {
    absl::StrAppend(&out, "<div><h3>Candidate actions</h3>", CandidatesHtml(s), "</div>");
  }
  if (!s.concepts.empty()) {
    absl::StrAppend(&out, "<div><h3>Key concepts</h3>", ConceptsHtml(s), "</div>");
  }
  absl::StrAppend(&out, "<div><h3>Completeness</h3>", GapsHtml(s), "</div>");
  absl::StrAppend(&out, "<div class=\"verdict\"><h3>Verdict</h3><span class=\"badge ",
                  VerdictClass(s.verdict), "\">", VerdictName(s.verdict), "</span>");
  if (!s.verdict_reason.empty()) {
    absl::StrAppend(&out, "<span class=\"reason\">", Esc(s.verdict_reason), "</span>");
  }
  absl::StrAppend(&out, "</div>");
  if (!s.feedback.empty()) {
    absl::StrAppend(&out, "<div><h3>Environment feedback</h3><div class=\"feedback\">",
                    Esc(s.feedback), "</div></div>");
  }
  absl::StrAppend(&out, "</div></div></section>\n");
  return out;
}

std::string HeaderHtml(const ExplainedEpisode& e) {
  std::string out = absl::StrCat(
      "<header class=\"top\"><div class=\"kicker\">VIPER explanation"
      " &middot; game ",
      e.game, " &middot; ", Esc(e.split), "</div><h1>", Esc(e.goal), "</h1><div class=\"badges\">");
  if (!e.task_type.empty()) {
    absl::StrAppend(&out, "<span class=\"badge b-plain\">", Esc(e.task_type), "</span>");
  }
  absl::StrAppend(
      &out,
      e.won ? "<span class=\"badge b-won\">won</span>" : "<span class=\"badge b-lost\">lost</span>",
      "<span class=\"badge b-plain\">", e.steps.size(), e.steps.size() == 1 ? " step" : " steps",
      "</span>");
  int counts[3] = {0, 0, 0};
  for (const ExplainedStep& s : e.steps) {
    const int v = static_cast<int>(s.verdict);
    if (v >= 0 && v < 3) ++counts[v];
  }
  for (Verdict v : {Verdict::kNeither, Verdict::kPerceptionError, Verdict::kReasoningError}) {
    absl::StrAppend(&out, "<span class=\"badge ", VerdictClass(v), "\">",
                    counts[static_cast<int>(v)], " &times; ", VerdictName(v), "</span>");
  }
  absl::StrAppend(&out, "</div><dl class=\"meta\"><dt>policy</dt><dd>", Esc(e.policy),
                  "</dd><dt>captioner</dt><dd>", Esc(e.captioner),
                  "</dd><dt>integrated gradients</dt><dd>", Esc(e.ig_method), ", ", e.ig_steps,
                  " steps</dd></dl>");
  absl::StrAppend(
      &out,
      "<div class=\"legend\"><span><span class=\"sw\" style=\"background:rgba(22,163,74,.7)\">",
      "</span><span class=\"sw\" style=\"background:rgba(22,163,74,.25)\"></span> word supports "
      "the",
      " chosen action</span><span><span class=\"sw\" style=\"background:rgba(220,38,38,.7)\">",
      "</span><span class=\"sw\" style=\"background:rgba(220,38,38,.25)\"></span> word opposes it",
      "</span><span class=\"muted\">shade &prop; |attribution| / the step&rsquo;s largest; hover",
      " a word for its value</span><span><span class=\"ramp\"></span> heatmap low &rarr; high",
      "</span><span><span class=\"bx\" style=\"background:rgb(34,197,94)\"></span>concept regions",
      "</span><span><span class=\"bx\" style=\"background:#fff;border:1px dashed #64748b\">",
      "</span>true boxes</span><span><span class=\"bx\" style=\"background:rgb(249,115,22)\">",
      "</span>baseline regions</span></div>");
  if (!e.steps.empty()) {
    absl::StrAppend(&out, "<nav class=\"steps\"><span class=\"muted\">steps</span>");
    for (const ExplainedStep& s : e.steps) {
      absl::StrAppend(&out, "<a href=\"#step-", s.step, "\" class=\"", VerdictClass(s.verdict),
                      "\" title=\"", VerdictName(s.verdict), "\">", s.step, "</a>");
    }
    absl::StrAppend(&out, "</nav>");
  }
  absl::StrAppend(&out, "</header>\n");
  return out;
}

}  // namespace

nlohmann::json EpisodeToJson(const ExplainedEpisode& episode) {
  nlohmann::json steps = nlohmann::json::array();
  for (const ExplainedStep& s : episode.steps) steps.push_back(StepJson(s));
  return {{"split", episode.split},
          {"game", episode.game},
          {"goal", episode.goal},
          {"task_type", episode.task_type},
          {"won", episode.won},
          {"policy", episode.policy},
          {"captioner", episode.captioner},
          {"ig_steps", episode.ig_steps},
          {"ig_method", episode.ig_method},
          {"steps", steps}};
}

absl::StatusOr<std::string> RenderHtml(const ExplainedEpisode& episode) {
  std::string out = absl::StrCat(
      "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
      "<meta name=\"viewport\" content=\"width=device-width,initial-scale=1\"><title>",
      Esc(absl::StrCat("VIPER explanation: ", episode.goal)), "</title><style>", kCss,
      "</style></head><body><main>\n", HeaderHtml(episode));
  for (const ExplainedStep& s : episode.steps) {
    absl::StatusOr<std::string> step = StepHtml(s);
    if (!step.ok()) {
      return absl::Status(step.status().code(),
                          absl::StrCat("step ", s.step, ": ", step.status().message()));
    }
    absl::StrAppend(&out, *step);
  }
  absl::StrAppend(&out, "</main></body></html>\n");
  return out;
}

absl::Status WriteReport(const ExplainedEpisode& episode, const std::string& dir) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) {
    return absl::ErrnoToStatus(ec.value(), absl::StrCat("cannot create report folder ", dir));
  }
  absl::StatusOr<std::string> html = RenderHtml(episode);
  if (!html.ok()) {
    return absl::Status(html.status().code(),
                        absl::StrCat(dir, "/report.html: ", html.status().message()));
  }
  // Captions from a model may hold invalid UTF-8: replace rather than throw.
  const std::string json =
      EpisodeToJson(episode).dump(2, ' ', false, nlohmann::json::error_handler_t::replace);
  if (absl::Status st = WriteFileAtomically(dir + "/report.html", *html); !st.ok()) return st;
  return WriteFileAtomically(dir + "/report.json", json + "\n");
}

}  // namespace viper::explain
