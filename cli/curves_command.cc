// `viper curves`: the quickstart's learning curves as one PNG, for a user who would rather look
// than read bc_log.json and metrics.csv: BC's valid_seen success and loss per epoch, PPO's
// success, losses and KL per update.
#include <algorithm>
#include <fstream>
#include <iostream>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "cli/commands.h"
#include "nlohmann/json.hpp"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace viper::cli {
namespace {

struct Series {
  std::string label;
  std::vector<std::pair<double, double>> points;  // (x, y)
  cv::Scalar colour;
};

struct Panel {
  std::string title;
  std::string x_label;
  std::vector<Series> series;
};

absl::StatusOr<std::vector<Panel>> BcPanels(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path));
  nlohmann::json log = nlohmann::json::parse(in, nullptr, false);
  if (log.is_discarded() || !log.is_array())
    return absl::InvalidArgumentError(absl::StrCat(path, " is not a JSON array of epochs"));
  Series success{"valid_seen success", {}, cv::Scalar(40, 140, 40)};
  Series loss{"loss", {}, cv::Scalar(180, 90, 30)};
  for (const nlohmann::json& e : log) {
    if (!e.is_object() || !e.contains("epoch")) continue;
    const double x = e["epoch"].get<double>();
    if (e.contains("valid_seen_success") && e["valid_seen_success"].is_number())
      success.points.push_back({x, e["valid_seen_success"].get<double>()});
    if (e.contains("loss") && e["loss"].is_number()) loss.points.push_back({x, e["loss"].get<double>()});
  }
  if (success.points.empty() && loss.points.empty())
    return absl::InvalidArgumentError(absl::StrCat(path, " holds no epoch with success or loss"));
  return std::vector<Panel>{{"BC: valid_seen success", "epoch", {success}},
                            {"BC: training loss", "epoch", {loss}}};
}

absl::StatusOr<std::vector<Panel>> PpoPanels(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path));
  std::string line;
  if (!std::getline(in, line)) return absl::InvalidArgumentError(absl::StrCat(path, " is empty"));
  const std::vector<std::string> header = absl::StrSplit(line, ',');
  auto column = [&](const std::string& name) {
    return static_cast<int>(std::find(header.begin(), header.end(), name) - header.begin());
  };
  const int update = column("update");
  if (update == static_cast<int>(header.size()))
    return absl::InvalidArgumentError(absl::StrCat(path, " has no 'update' column"));
  struct Wanted {
    const char* column;
    int panel;
    cv::Scalar colour;
  };
  const std::vector<Wanted> wanted = {{"success", 0, cv::Scalar(40, 140, 40)},
                                      {"policy_loss", 1, cv::Scalar(180, 90, 30)},
                                      {"value_loss", 1, cv::Scalar(30, 30, 200)},
                                      {"approx_kl", 2, cv::Scalar(150, 40, 150)}};
  std::vector<Panel> panels = {{"PPO: success of the episodes of each update", "update", {}},
                               {"PPO: losses", "update", {}},
                               {"PPO: approximate KL", "update", {}}};
  std::vector<int> index;
  for (const Wanted& w : wanted) {
    index.push_back(column(w.column));
    panels[w.panel].series.push_back({w.column, {}, w.colour});
  }
  std::vector<int> slot(wanted.size());  // each wanted column's place in its panel
  std::vector<int> count(panels.size(), 0);
  for (size_t i = 0; i < wanted.size(); ++i) slot[i] = count[wanted[i].panel]++;
  while (std::getline(in, line)) {
    const std::vector<std::string> cells = absl::StrSplit(line, ',');
    double x = 0;
    if (cells.size() != header.size() || !absl::SimpleAtod(cells[update], &x)) continue;
    for (size_t i = 0; i < wanted.size(); ++i) {
      double y = 0;
      if (index[i] < static_cast<int>(cells.size()) && absl::SimpleAtod(cells[index[i]], &y))
        panels[wanted[i].panel].series[slot[i]].points.push_back({x, y});
    }
  }
  return panels;
}

void DrawPanel(cv::Mat& image, const cv::Rect& box, const Panel& panel) {
  const cv::Scalar ink(30, 30, 30), grid(225, 225, 225);
  cv::putText(image, panel.title, {box.x + 8, box.y + 20}, cv::FONT_HERSHEY_SIMPLEX, 0.5, ink, 1, cv::LINE_AA);
  const cv::Rect plot(box.x + 60, box.y + 32, box.width - 80, box.height - 70);
  double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
  for (const Series& s : panel.series) {
    for (const auto& [x, y] : s.points) {
      x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
    }
  }
  cv::rectangle(image, plot, ink, 1);
  if (x0 > x1) {
    cv::putText(image, "no data", {plot.x + 10, plot.y + 30}, cv::FONT_HERSHEY_SIMPLEX, 0.5, ink, 1, cv::LINE_AA);
    return;
  }
  if (y0 == y1) y0 -= 0.5, y1 += 0.5;
  if (x0 == x1) x0 -= 0.5, x1 += 0.5;
  auto to_pixel = [&](double x, double y) {
    return cv::Point(plot.x + static_cast<int>((x - x0) / (x1 - x0) * plot.width),
                     plot.y + plot.height - static_cast<int>((y - y0) / (y1 - y0) * plot.height));
  };
  for (int k = 1; k < 4; ++k) {
    const int gy = plot.y + plot.height * k / 4;
    cv::line(image, {plot.x + 1, gy}, {plot.x + plot.width - 1, gy}, grid, 1);
  }
  auto label = [&](const std::string& text, cv::Point at) {
    cv::putText(image, text, at, cv::FONT_HERSHEY_SIMPLEX, 0.38, ink, 1, cv::LINE_AA);
  };
  label(absl::StrFormat("%.3g", y1), {box.x + 4, plot.y + 10});
  label(absl::StrFormat("%.3g", y0), {box.x + 4, plot.y + plot.height});
  label(absl::StrFormat("%g", x0), {plot.x, plot.y + plot.height + 16});
  label(absl::StrFormat("%g", x1), {plot.x + plot.width - 20, plot.y + plot.height + 16});
  label(panel.x_label, {plot.x + plot.width / 2 - 20, plot.y + plot.height + 16});
  int legend_x = plot.x + 4;
  for (const Series& s : panel.series) {
    for (size_t i = 1; i < s.points.size(); ++i) {
      cv::line(image, to_pixel(s.points[i - 1].first, s.points[i - 1].second),
               to_pixel(s.points[i].first, s.points[i].second), s.colour, 2, cv::LINE_AA);
    }
    for (const auto& [x, y] : s.points) cv::circle(image, to_pixel(x, y), 3, s.colour, -1, cv::LINE_AA);
    cv::putText(image, s.label, {legend_x, box.y + box.height - 10}, cv::FONT_HERSHEY_SIMPLEX, 0.4, s.colour, 1,
                cv::LINE_AA);
    legend_x += 12 + 8 * static_cast<int>(s.label.size());
  }
}

}  // namespace

int Curves(const Args& args) {
  ArgParser p("curves",
              "Draws learning curves as one PNG: BC's valid_seen success and loss per epoch "
              "(bc_log.json) and PPO's success, losses and KL per update (metrics.csv).");
  p.AddString("bc", "", "BC's bc_log.json");
  p.AddString("ppo", "", "a PPO run's metrics.csv");
  p.AddRequired("out", "the PNG to write");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  std::vector<Panel> panels;
  if (!p.GetString("bc").empty()) {
    absl::StatusOr<std::vector<Panel>> bc = BcPanels(p.GetString("bc"));
    if (!bc.ok()) return Fail(bc.status());
    panels.insert(panels.end(), bc->begin(), bc->end());
  }
  if (!p.GetString("ppo").empty()) {
    absl::StatusOr<std::vector<Panel>> ppo = PpoPanels(p.GetString("ppo"));
    if (!ppo.ok()) return Fail(ppo.status());
    panels.insert(panels.end(), ppo->begin(), ppo->end());
  }
  if (panels.empty()) return Fail(absl::InvalidArgumentError("give --bc, --ppo or both"));
  constexpr int kWidth = 480, kHeight = 260;
  const int rows = (static_cast<int>(panels.size()) + 1) / 2;
  cv::Mat image(rows * kHeight, 2 * kWidth, CV_8UC3, cv::Scalar(255, 255, 255));
  for (size_t i = 0; i < panels.size(); ++i) {
    DrawPanel(image, cv::Rect((i % 2) * kWidth, (i / 2) * kHeight, kWidth, kHeight), panels[i]);
  }
  if (!cv::imwrite(p.GetString("out"), image)) {
    return Fail(absl::PermissionDeniedError(absl::StrCat("cannot write ", p.GetString("out"))));
  }
  std::cout << "curves: " << panels.size() << " panels written to " << p.GetString("out") << "\n";
  return 0;
}

}  // namespace viper::cli
