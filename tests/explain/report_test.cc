#include "explain/report/report.h"

#include <unistd.h>

#include <filesystem>
#include <string>
#include <vector>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "common/file_io.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace viper::explain {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;

constexpr int kSize = 64;

size_t Count(const std::string& text, const std::string& needle) {
  size_t n = 0;
  for (size_t pos = text.find(needle); pos != std::string::npos;
       pos = text.find(needle, pos + needle.size())) {
    ++n;
  }
  return n;
}

cv::Mat Frame(const cv::Scalar& background) {
  cv::Mat m(kSize, kSize, CV_8UC3, background);
  cv::circle(m, {20, 24}, 9, cv::Scalar(220, 30, 30), cv::FILLED);
  cv::rectangle(m, cv::Rect(38, 36, 18, 14), cv::Scalar(120, 80, 40), cv::FILLED);
  return m;
}

// A Gaussian blob around `centre`, max 1.
cv::Mat Heatmap(cv::Point centre) {
  cv::Mat h(kSize, kSize, CV_32FC1);
  for (int y = 0; y < kSize; ++y) {
    for (int x = 0; x < kSize; ++x) {
      const double d2 = (x - centre.x) * (x - centre.x) + (y - centre.y) * (y - centre.y);
      h.at<float>(y, x) = static_cast<float>(std::exp(-d2 / 60.0));
    }
  }
  return h;
}

Region MakeRegion(cv::Rect box, cv::Point peak, double mass) {
  Region r;
  r.mask = cv::Mat::zeros(kSize, kSize, CV_8UC1);
  r.mask(box).setTo(255);
  r.box = box;
  r.peak = peak;
  r.mass = mass;
  return r;
}

// Words of `caption` split at spaces, with their byte ranges and the given scores.
std::vector<WordAttribution> Words(const std::string& caption, const std::vector<double>& scores) {
  std::vector<WordAttribution> words;
  size_t pos = 0;
  for (double score : scores) {
    while (pos < caption.size() && caption[pos] == ' ') ++pos;
    size_t end = caption.find(' ', pos);
    if (end == std::string::npos) end = caption.size();
    words.push_back({caption.substr(pos, end - pos), pos, end, score});
    pos = end;
  }
  return words;
}

ExplainedEpisode MakeEpisode() {
  ExplainedEpisode e;
  e.split = "valid_seen";
  e.game = 7;
  e.goal = "put a clean apple in fridge";
  e.task_type = "pick_clean_then_place_in_recep";
  e.won = false;
  e.policy = "runs/policy/step_1200";
  e.captioner = "viper-captioner-tiny";
  e.ig_steps = 32;
  e.ig_method = "gausslegendre";

  ExplainedStep s0;
  s0.step = 0;
  s0.frame = Frame(cv::Scalar(200, 210, 220));
  s0.caption = "you see an apple & <script> on the countertop";
  s0.ground_truth = "an apple and a knife on the countertop";
  s0.words = Words(s0.caption, {0.01, -0.02, 0.0, 0.9, 0.05, -0.3, 0.0, 0.0, 0.4});
  s0.words_completeness_gap = 0.012;
  s0.words_delta = 1.5;
  s0.candidates = {{"go to fridge 1", 0.1}, {"take apple 1 from countertop 1", 0.7}, {"look", 0.2}};
  s0.chosen = 1;
  ConceptLocalisation apple;
  apple.concept_word = "apple";
  apple.word_score = 0.9;
  apple.heatmap = Heatmap({20, 24});
  apple.regions = {MakeRegion(cv::Rect(11, 15, 19, 19), {20, 24}, 0.62)};
  apple.completeness_gap = -0.004;
  apple.delta = 0.8;
  apple.truth.visible = true;
  apple.truth.boxes = {cv::Rect(11, 15, 19, 19)};
  apple.pointing_hit = true;
  apple.iou = 0.83;
  apple.baseline_pointing_hit = false;
  apple.baseline_iou = 0.12;
  s0.concepts = {apple};
  s0.baseline_heatmap = Heatmap({47, 43});
  s0.baseline_regions = {MakeRegion(cv::Rect(38, 36, 18, 14), {47, 43}, 0.4)};
  s0.verdict = Verdict::kReasoningError;
  s0.verdict_reason = "the caption names the apple but the policy went elsewhere";
  s0.feedback = "You pick up the apple 1 from the countertop 1.";

  ExplainedStep s1;
  s1.step = 1;
  s1.frame = Frame(cv::Scalar(230, 230, 200));
  s1.caption = "you see a fridge";
  s1.ground_truth = "a fridge and an egg";
  s1.words = Words(s1.caption, {0.0, 0.1, 0.0, 0.5});
  s1.candidates = {{"open fridge 1", 0.8}, {"look", 0.2}};
  s1.chosen = 0;
  ConceptLocalisation fridge;
  fridge.concept_word = "fridge";
  fridge.word_score = 0.5;
  fridge.heatmap = Heatmap({40, 40});
  fridge.regions = {MakeRegion(cv::Rect(30, 30, 20, 20), {40, 40}, 0.5)};
  fridge.truth.visible = false;
  s1.concepts = {fridge};
  s1.verdict = Verdict::kPerceptionError;
  s1.verdict_reason = "goal object \"egg\" is visible but not in the caption";
  s1.feedback = "You open the fridge 1.";
  s1.won = false;

  e.steps = {s0, s1};
  return e;
}

std::string FreshDir(const std::string& name) {
  const std::string dir = absl::StrCat(::testing::TempDir(), "/viper_report_", name, "_", getpid());
  std::filesystem::remove_all(dir);
  return dir;
}

TEST(ReportTest, VerdictNames) {
  EXPECT_STREQ(VerdictName(Verdict::kNeither), "neither");
  EXPECT_STREQ(VerdictName(Verdict::kPerceptionError), "perception error");
  EXPECT_STREQ(VerdictName(Verdict::kReasoningError), "reasoning error");
}

TEST(ReportTest, HtmlHasTextEscapedAndImages) {
  const ExplainedEpisode e = MakeEpisode();
  absl::StatusOr<std::string> html = RenderHtml(e);
  ASSERT_TRUE(html.ok()) << html.status();

  EXPECT_THAT(*html, HasSubstr("put a clean apple in fridge"));
  EXPECT_THAT(*html, HasSubstr("pick_clean_then_place_in_recep"));
  EXPECT_THAT(*html, HasSubstr("viper-captioner-tiny"));
  EXPECT_THAT(*html, HasSubstr("gausslegendre"));
  for (const ExplainedStep& s : e.steps) {
    for (const WordAttribution& w : s.words) {
      if (w.word == "&" || w.word == "<script>") continue;
      EXPECT_THAT(*html, HasSubstr(absl::StrCat(">", w.word, "</span>"))) << w.word;
    }
    EXPECT_THAT(*html, HasSubstr(s.ground_truth));
    EXPECT_THAT(*html, HasSubstr(s.feedback));
  }
  // Every word is one shaded span, the text between them kept.
  EXPECT_EQ(Count(*html, "<span class=\"w\""), 13u);
  EXPECT_THAT(*html, HasSubstr(">&amp;</span>"));
  EXPECT_THAT(*html, HasSubstr(">&lt;script&gt;</span>"));
  EXPECT_THAT(*html, Not(HasSubstr("<script")));
  EXPECT_THAT(*html, HasSubstr("&quot;egg&quot;"));  // the reason's quotes are escaped

  // Step 0: frame, concept overlay, baseline overlay; step 1: frame, concept overlay.
  EXPECT_EQ(Count(*html, "data:image/png;base64,"), 5u);
  // Self-contained: no external resources.
  EXPECT_THAT(*html, Not(HasSubstr("http://")));
  EXPECT_THAT(*html, Not(HasSubstr("https://")));
  EXPECT_THAT(*html, Not(HasSubstr("<link")));

  EXPECT_THAT(*html, HasSubstr("class=\"badge v-reasoning\">reasoning error</span>"));
  EXPECT_THAT(*html, HasSubstr("class=\"badge v-perception\">perception error</span>"));
  EXPECT_THAT(*html, HasSubstr("baseline: action &rarr; pixels without text"));
  EXPECT_THAT(*html, HasSubstr("&#10003; hit"));
  EXPECT_THAT(*html, HasSubstr("0.83"));
  EXPECT_THAT(*html, HasSubstr("not drawn in the frame"));
  EXPECT_THAT(*html, HasSubstr("&#10007; miss</span> 0.12"));  // the baseline's scores
  EXPECT_EQ(Count(*html, ">baseline</th>"), 1u);               // only where it was computed

  // Candidates sorted by probability, the chosen one highlighted.
  const size_t take = html->find(">&#9654; take apple 1 from countertop 1<");
  const size_t look = html->find(">look<");
  const size_t go = html->find(">go to fridge 1<");
  ASSERT_NE(take, std::string::npos);
  ASSERT_NE(look, std::string::npos);
  ASSERT_NE(go, std::string::npos);
  EXPECT_LT(take, look);
  EXPECT_LT(look, go);
  EXPECT_EQ(Count(*html, "class=\"cand chosen\""), 2u);
}

TEST(ReportTest, ImagesDecodeToFramePictures) {
  absl::StatusOr<std::string> html = RenderHtml(MakeEpisode());
  ASSERT_TRUE(html.ok()) << html.status();
  const std::string marker = "data:image/png;base64,";
  std::vector<cv::Size> sizes;
  for (size_t pos = html->find(marker); pos != std::string::npos;
       pos = html->find(marker, pos + 1)) {
    const size_t begin = pos + marker.size();
    const size_t end = html->find('"', begin);
    std::string png;
    ASSERT_TRUE(absl::Base64Unescape(html->substr(begin, end - begin), &png));
    cv::Mat img = cv::imdecode(std::vector<uchar>(png.begin(), png.end()), cv::IMREAD_COLOR);
    ASSERT_FALSE(img.empty());
    sizes.push_back(img.size());
  }
  ASSERT_EQ(sizes.size(), 5u);
  EXPECT_EQ(sizes[0], cv::Size(kSize, kSize));  // the frame as the agent saw it
  // Overlays are upscaled by a whole factor towards the 240 px display size.
  EXPECT_EQ(sizes[1], cv::Size(3 * kSize, 3 * kSize));
  EXPECT_EQ(sizes[2], cv::Size(3 * kSize, 3 * kSize));
}

TEST(ReportTest, BadWordRangesStillShowEveryWord) {
  ExplainedEpisode e = MakeEpisode();
  e.steps.resize(1);
  e.steps[0].words[3].end = 1000;  // out of the caption
  e.steps[0].frame = cv::Mat();    // and no picture at all
  absl::StatusOr<std::string> html = RenderHtml(e);
  ASSERT_TRUE(html.ok()) << html.status();
  EXPECT_EQ(Count(*html, "<span class=\"w\""), 9u);
  EXPECT_THAT(*html, HasSubstr(">&lt;script&gt;</span>"));
  EXPECT_EQ(Count(*html, "data:image/png;base64,"), 0u);
  EXPECT_THAT(*html, HasSubstr("no frame"));
}

TEST(ReportTest, JsonHasStepsScoresAndBoxes) {
  const nlohmann::json j = EpisodeToJson(MakeEpisode());
  EXPECT_EQ(j["goal"], "put a clean apple in fridge");
  EXPECT_EQ(j["game"], 7);
  EXPECT_EQ(j["split"], "valid_seen");
  EXPECT_EQ(j["ig_steps"], 32);
  EXPECT_EQ(j["won"], false);
  ASSERT_EQ(j["steps"].size(), 2u);

  const nlohmann::json& s0 = j["steps"][0];
  ASSERT_EQ(s0["words"].size(), 9u);
  EXPECT_EQ(s0["words"][3]["word"], "apple");
  EXPECT_DOUBLE_EQ(s0["words"][3]["score"].get<double>(), 0.9);
  EXPECT_DOUBLE_EQ(s0["words"][5]["score"].get<double>(), -0.3);
  EXPECT_EQ(s0["words"][5]["word"], "<script>");
  ASSERT_EQ(s0["candidates"].size(), 3u);
  EXPECT_DOUBLE_EQ(s0["candidates"][1]["probability"].get<double>(), 0.7);
  EXPECT_EQ(s0["chosen"], 1);
  EXPECT_EQ(s0["chosen_action"], "take apple 1 from countertop 1");

  const nlohmann::json& c = s0["concepts"][0];
  EXPECT_EQ(c["word"], "apple");
  EXPECT_EQ(c["regions"][0]["box"], nlohmann::json({11, 15, 19, 19}));
  EXPECT_EQ(c["regions"][0]["peak"], nlohmann::json({20, 24}));
  EXPECT_DOUBLE_EQ(c["regions"][0]["mass"].get<double>(), 0.62);
  EXPECT_EQ(c["truth"]["boxes"][0], nlohmann::json({11, 15, 19, 19}));
  EXPECT_EQ(c["truth"]["visible"], true);
  EXPECT_EQ(c["pointing_hit"], true);
  EXPECT_DOUBLE_EQ(c["iou"].get<double>(), 0.83);
  EXPECT_DOUBLE_EQ(c["completeness_gap"].get<double>(), -0.004);
  EXPECT_DOUBLE_EQ(c["delta"].get<double>(), 0.8);
  EXPECT_EQ(c["baseline_pointing_hit"], false);
  EXPECT_DOUBLE_EQ(c["baseline_iou"].get<double>(), 0.12);
  EXPECT_EQ(s0["baseline_regions"][0]["box"], nlohmann::json({38, 36, 18, 14}));
  EXPECT_EQ(s0["verdict"], "reasoning error");
  EXPECT_EQ(j["steps"][1]["verdict"], "perception error");
  EXPECT_EQ(j["steps"][1]["baseline_regions"].size(), 0u);
  EXPECT_EQ(j["steps"][1]["feedback"], "You open the fridge 1.");
}

TEST(ReportTest, WritesBothFiles) {
  const std::string dir = FreshDir("write") + "/nested/report";
  ASSERT_TRUE(WriteReport(MakeEpisode(), dir).ok());
  ASSERT_TRUE(std::filesystem::exists(dir + "/report.html"));
  ASSERT_TRUE(std::filesystem::exists(dir + "/report.json"));
  absl::StatusOr<std::string> html = ReadTextFile(dir + "/report.html");
  ASSERT_TRUE(html.ok()) << html.status();
  EXPECT_THAT(*html, HasSubstr("put a clean apple in fridge"));
  absl::StatusOr<std::string> text = ReadTextFile(dir + "/report.json");
  ASSERT_TRUE(text.ok()) << text.status();
  const nlohmann::json j = nlohmann::json::parse(*text, nullptr, /*allow_exceptions=*/false);
  ASSERT_FALSE(j.is_discarded());
  EXPECT_EQ(j["steps"].size(), 2u);
  EXPECT_FALSE(std::filesystem::exists(dir + "/report.json.tmp"));
  std::filesystem::remove_all(FreshDir("write"));
}

TEST(ReportTest, InvalidUtf8DoesNotThrow) {
  ExplainedEpisode e = MakeEpisode();
  e.steps[1].caption = "a fridge \xff\xfe";
  const std::string dir = FreshDir("utf8");
  EXPECT_TRUE(WriteReport(e, dir).ok());
  std::filesystem::remove_all(dir);
}

TEST(ReportTest, ImpossiblePathNamesIt) {
  const std::string dir = "/proc/viper_report_test/out";
  absl::Status st = WriteReport(MakeEpisode(), dir);
  ASSERT_FALSE(st.ok());
  EXPECT_THAT(std::string(st.message()), HasSubstr(dir));
}

}  // namespace
}  // namespace viper::explain
