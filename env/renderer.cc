#include "absl/strings/string_view.h"
#include "env/renderer.h"

#include <algorithm>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "common/random.h"
#include "env/icons.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace viper::env {
namespace {

constexpr int kDesign = 300;  // frames are drawn at 300x300 and resized for other sizes
constexpr float kObjectHalf = 29.0f;

const std::array<Rgb, kNumRoomTypes> kWall = {Rgb(236, 226, 192), Rgb(226, 212, 192),
                                              Rgb(202, 216, 232), Rgb(202, 230, 228)};
const std::array<Rgb, kNumRoomTypes> kFloor = {Rgb(150, 150, 140), Rgb(140, 100, 70),
                                               Rgb(120, 95, 80), Rgb(170, 180, 185)};

Rgb Jitter(Rgb c, Rng& rng, double amount) {
  return Rgb(c[0] * rng.UniformReal(1 - amount, 1 + amount), c[1] * rng.UniformReal(1 - amount, 1 + amount),
             c[2] * rng.UniformReal(1 - amount, 1 + amount));
}

// A receptacle type whose objects are described as "in it" although it has no door.
bool IsOpenContainer(const std::string& type) {
  return type == "SinkBasin" || type == "BathtubBasin" || type == "GarbageCan" || type == "LaundryHamper";
}

std::string CountPhrase(const std::string& noun, int count, bool lit = false) {
  static const char* const kNumbers[] = {"", "", "two", "three"};
  const std::string adj = lit ? "lit " : "";
  if (count == 1) return absl::StrCat(Article(adj + noun), " ", adj, noun);
  if (count <= 3) return absl::StrCat(kNumbers[count], " ", adj, PluralNoun(noun));
  return absl::StrCat("several ", adj, PluralNoun(noun));
}

std::string JoinAnd(const std::vector<std::string>& items) {
  if (items.size() <= 1) return items.empty() ? "" : items[0];
  return absl::StrCat(absl::StrJoin(items.begin(), items.end() - 1, ", "), " and ", items.back());
}

// Groups equal nouns in first-appearance order: {"apple", "mug", "apple"} -> a... two apples, a mug.
std::vector<std::string> GroupPhrases(const std::vector<std::string>& nouns) {
  std::vector<std::pair<std::string, int>> groups;
  for (const auto& n : nouns) {
    auto it = std::find_if(groups.begin(), groups.end(), [&](const auto& g) { return g.first == n; });
    if (it == groups.end()) groups.push_back({n, 1});
    else ++it->second;
  }
  std::vector<std::string> out;
  for (const auto& [n, c] : groups) out.push_back(CountPhrase(n, c));
  return out;
}

std::string Capitalise(std::string s) {
  if (!s.empty()) s[0] = absl::ascii_toupper(s[0]);
  return s;
}

std::string RoomNatural(RoomType r) { return NaturalName(RoomTypeName(r)); }

Rgb FurnitureTone(const FloorPlan& plan) {
  Rng rng(MixSeed(plan.style_seed, 1));
  return Jitter(Rgb(165, 118, 78), rng, 0.15);
}

}  // namespace

cv::Mat Frame::Mask(size_t i) const { return labels == entities.at(i).label; }

std::string DescribeView(const HouseholdEnv& env) {
  const Catalog& cat = Catalog::Get();
  const FloorPlan& plan = env.plan();
  std::string text;
  if (env.location() == kMiddleOfRoom) {
    std::vector<std::string> nouns;
    for (const auto& r : plan.receptacles) nouns.push_back(cat.receptacle(r.type).natural);
    text = absl::StrCat("The middle of ", Article(RoomNatural(plan.room)), " ", RoomNatural(plan.room),
                        " with ", JoinAnd(GroupPhrases(nouns)), ".");
  } else {
    const int r = env.location();
    const ReceptacleTypeInfo& rt = cat.receptacle(plan.receptacles[r].type);
    std::vector<std::string> items;
    std::string floor_lamp;
    for (int l : env.LampsAt(r)) {
      const LampInstance& lamp = plan.lamps[l];
      const std::string phrase = CountPhrase(lamp.type == LampType::kDeskLamp ? "desk lamp" : "floor lamp", 1,
                                             env.lamp_on(l));
      if (lamp.type == LampType::kDeskLamp) items.push_back(phrase);
      else floor_lamp = phrase;
    }
    const bool visible_inside = !rt.openable || env.is_open(r);
    if (visible_inside) {
      std::vector<std::string> nouns;
      for (int o : env.ObjectsIn(r)) nouns.push_back(cat.object(env.game().objects[o].type).natural);
      for (auto& p : GroupPhrases(nouns)) items.push_back(std::move(p));
    }
    const bool inside = rt.openable || IsOpenContainer(rt.name);
    if (rt.openable && !env.is_open(r)) {
      text = absl::StrCat("a closed ", rt.natural);
    } else if (items.empty()) {
      text = rt.openable ? absl::StrCat("an open ", rt.natural, " with nothing in it")
                         : absl::StrCat(Article(std::string("empty")), " empty ", rt.natural);
    } else {
      text = absl::StrCat(rt.openable ? "an open " : absl::StrCat(Article(rt.natural), " "), rt.natural,
                          " with ", JoinAnd(items), inside ? " in it" : " on it");
    }
    if (!floor_lamp.empty()) absl::StrAppend(&text, " next to ", floor_lamp);
    text = Capitalise(text) + ".";
  }
  if (env.held() >= 0) {
    const std::string& noun = cat.object(env.game().objects[env.held()].type).natural;
    absl::StrAppend(&text, " ", Capitalise(absl::StrCat(Article(noun), " ", noun)), " is held in the foreground.");
  }
  return text;
}

namespace {

// The frame being drawn and the pen that draws it. Each entity gets the next instance label, and
// its box is what the pen covered between BeginEntity and EndEntity.
class Canvas {
 public:
  explicit Canvas(Frame* frame) : frame_(frame), pen_(&frame->rgb, &frame->labels) {}

  Pen& pen() { return pen_; }

  void BeginEntity(EntityKind kind, std::string name, std::string type) {
    pen_.ResetBox();
    pen_.set_label(next_label_);
    pen_.set_shade(1.0);
    frame_->entities.push_back({kind, std::move(name), std::move(type), cv::Rect(), next_label_});
    ++next_label_;
  }
  void EndEntity() { frame_->entities.back().box = pen_.box(); }

 private:
  Frame* frame_;
  Pen pen_;
  uint8_t next_label_ = 1;
};

// Wall above the horizon, floor below, in the floor plan's jittered room colours. The horizon is
// higher in the middle of the room, whose wide view shows more floor.
void PaintBackground(const HouseholdEnv& env, Frame* frame) {
  const FloorPlan& plan = env.plan();
  frame->rgb.create(kDesign, kDesign, CV_8UC3);
  frame->labels = cv::Mat::zeros(kDesign, kDesign, CV_8UC1);
  Rng style(MixSeed(plan.style_seed, 2));
  const int room = static_cast<int>(plan.room);
  const int horizon = env.location() == kMiddleOfRoom ? 150 : 200;
  frame->rgb(cv::Rect(0, 0, kDesign, horizon)).setTo(Jitter(kWall[room], style, 0.05));
  frame->rgb(cv::Rect(0, horizon, kDesign, kDesign - horizon))
      .setTo(Jitter(kFloor[room], style, 0.08));
}

// A wide view of the furniture, in rows.
void DrawRoomView(const HouseholdEnv& env, Rgb tone, Canvas& canvas) {
  const Catalog& cat = Catalog::Get();
  const FloorPlan& plan = env.plan();
  Pen& pen = canvas.pen();
  const int n = static_cast<int>(plan.receptacles.size());
  const int rows = n <= 7 ? 1 : (n <= 16 ? 2 : 3);
  const int cols = (n + rows - 1) / rows;
  const float cell_w = static_cast<float>(kDesign - 10) / cols;
  const float top = 40, bottom = 290;
  const float cell_h = (bottom - top) / rows;
  for (int i = 0; i < n; ++i) {
    const int row = i / cols, col = i % cols;
    const auto& r = plan.receptacles[i];
    canvas.BeginEntity(EntityKind::kReceptacle, r.name, cat.receptacle(r.type).natural);
    pen.Place(5 + cell_w * (col + 0.5f), top + cell_h * (row + 0.5f), cell_w * 0.46f,
              std::min(cell_h * 0.45f, cell_w * 0.75f));
    DrawReceptacle(pen, r.type, env.is_open(i), tone);
    canvas.EndEntity();
  }
}

// Where things stand on a drawn receptacle, in frame pixels: from x0 to x1 along base_y.
struct StandingLine {
  float base_y, x0, x1;
};

// The receptacle the agent stands at, filling the view.
StandingLine DrawCloseReceptacle(const HouseholdEnv& env, Rgb tone, Canvas& canvas) {
  const int r = env.location();
  const auto& rec = env.plan().receptacles[r];
  canvas.BeginEntity(EntityKind::kReceptacle, rec.name,
                     Catalog::Get().receptacle(rec.type).natural);
  // Holding something: the receptacle moves up so the held object does not cover its contents.
  const bool holding = env.held() >= 0;
  const float rcx = 150, rcy = holding ? 158 : 180, rhx = 125, rhy = holding ? 84 : 100;
  canvas.pen().Place(rcx, rcy, rhx, rhy);
  const Surface surface = DrawReceptacle(canvas.pen(), rec.type, env.is_open(r), tone);
  canvas.EndEntity();
  return {rcy + surface.y * rhy, rcx + surface.x0 * rhx, rcx + surface.x1 * rhx};
}

// A desk lamp (plan.lamps[index]) or an object (game.objects[index]) standing on the receptacle.
struct Item {
  bool lamp;
  int index;
};

// What stands on the receptacle: desk lamps, then its objects if they are visible.
std::vector<Item> ItemsOnReceptacle(const HouseholdEnv& env, int r) {
  const FloorPlan& plan = env.plan();
  std::vector<Item> items;
  for (int l : env.LampsAt(r)) {
    if (plan.lamps[l].type == LampType::kDeskLamp) items.push_back({true, l});
  }
  if (!Catalog::Get().receptacle(plan.receptacles[r].type).openable || env.is_open(r)) {
    for (int o : env.ObjectsIn(r)) items.push_back({false, o});
  }
  return items;
}

// One item standing on `baseline` centred at cx. Objects get their own size, offset and shade
// jitter, seeded by the game and the object so that they do not change from frame to frame.
void DrawItem(const HouseholdEnv& env, const Item& item, float cx, float baseline, float scale,
              Canvas& canvas) {
  const Catalog& cat = Catalog::Get();
  Pen& pen = canvas.pen();
  if (item.lamp) {
    const LampInstance& lamp = env.plan().lamps[item.index];
    canvas.BeginEntity(EntityKind::kLamp, lamp.name, "desk lamp");
    const float h = kObjectHalf * 1.5f * scale;
    pen.Place(cx, baseline - h, h, h);
    DrawLamp(pen, lamp.type, env.lamp_on(item.index));
  } else {
    const Game& game = env.game();
    const ObjectInstance& obj = game.objects[item.index];
    Rng jitter(MixSeed(game.seed, static_cast<uint64_t>(item.index), 77));
    const float s = scale * static_cast<float>(jitter.UniformReal(0.9, 1.1));
    const float dx = static_cast<float>(jitter.UniformReal(-4, 4));
    const float h = kObjectHalf * s;
    canvas.BeginEntity(EntityKind::kObject, obj.name, cat.object(obj.type).natural);
    pen.set_shade(jitter.UniformReal(0.88, 1.1));
    pen.Place(cx + dx, baseline - h, h, h);
    DrawObjectIcon(pen, obj.type);
  }
  canvas.EndEntity();
}

// One row, evenly spaced; crowded rows shrink. Every other item stands a little further back
// (higher, drawn first) so neighbours overlap without hiding each other.
void DrawItemRow(const HouseholdEnv& env, const std::vector<Item>& items, const StandingLine& line,
                 Canvas& canvas) {
  const int n = static_cast<int>(items.size());
  const float crowd = n <= 3 ? 1.0f : (n == 4 ? 0.9f : (n == 5 ? 0.8f : 0.72f));
  auto slot_x = [&](int k) { return line.x0 + (line.x1 - line.x0) * (k + 0.5f) / std::max(1, n); };
  for (int pass = 1; pass >= 0; --pass) {
    for (int k = pass; k < n; k += 2) {
      DrawItem(env, items[k], slot_x(k), line.base_y - (pass == 1 && n > 3 ? 10.0f : 0.0f), crowd,
               canvas);
    }
  }
}

// Floor lamps stand beside the receptacle, at the right edge.
void DrawFloorLamps(const HouseholdEnv& env, int r, Canvas& canvas) {
  const FloorPlan& plan = env.plan();
  for (int l : env.LampsAt(r)) {
    if (plan.lamps[l].type != LampType::kFloorLamp) continue;
    canvas.BeginEntity(EntityKind::kLamp, plan.lamps[l].name, "floor lamp");
    canvas.pen().Place(268, 200, 30, 92);
    DrawLamp(canvas.pen(), LampType::kFloorLamp, env.lamp_on(l));
    canvas.EndEntity();
  }
}

// The view at a receptacle: the receptacle, what stands on it, and floor lamps beside it.
void DrawReceptacleView(const HouseholdEnv& env, Rgb tone, Canvas& canvas) {
  const StandingLine line = DrawCloseReceptacle(env, tone, canvas);
  DrawItemRow(env, ItemsOnReceptacle(env, env.location()), line, canvas);
  DrawFloorLamps(env, env.location(), canvas);
}

// The held object, in the bottom-right foreground over everything else.
void DrawHeldObject(const HouseholdEnv& env, Canvas& canvas) {
  const ObjectInstance& obj = env.game().objects[env.held()];
  canvas.BeginEntity(EntityKind::kHeldObject, obj.name, Catalog::Get().object(obj.type).natural);
  canvas.pen().Place(236, 266, 34, 34);
  DrawObjectIcon(canvas.pen(), obj.type);
  canvas.EndEntity();
}

// Scales the design-size frame to `size`; labels are resized without blending, so that every
// pixel keeps one entity's label, and boxes are scaled outwards.
void ResizeFrame(int size, Frame* frame) {
  cv::Mat rgb, labels;
  cv::resize(frame->rgb, rgb, cv::Size(size, size), 0, 0,
             size < kDesign ? cv::INTER_AREA : cv::INTER_LINEAR);
  cv::resize(frame->labels, labels, cv::Size(size, size), 0, 0, cv::INTER_NEAREST);
  frame->rgb = rgb;
  frame->labels = labels;
  const double f = static_cast<double>(size) / kDesign;
  for (auto& e : frame->entities) {
    e.box = cv::Rect(cvFloor(e.box.x * f), cvFloor(e.box.y * f), cvCeil(e.box.width * f),
                     cvCeil(e.box.height * f)) &
            cv::Rect(0, 0, size, size);
  }
}

}  // namespace

Renderer::Renderer(int size) : size_(size) {}

Frame Renderer::Render(const HouseholdEnv& env) const {
  Frame frame;
  PaintBackground(env, &frame);
  const Rgb tone = FurnitureTone(env.plan());
  Canvas canvas(&frame);
  if (env.location() == kMiddleOfRoom) {
    DrawRoomView(env, tone, canvas);
  } else {
    DrawReceptacleView(env, tone, canvas);
  }
  if (env.held() >= 0) DrawHeldObject(env, canvas);
  frame.description = DescribeView(env);
  if (size_ != kDesign) ResizeFrame(size_, &frame);
  return frame;
}

absl::StatusOr<std::string> EncodePng(const cv::Mat& rgb) {
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  std::vector<uchar> buf;
  if (!cv::imencode(".png", bgr, buf)) return absl::InternalError("PNG encoding failed");
  return std::string(buf.begin(), buf.end());
}

absl::Status WritePng(const cv::Mat& rgb, const std::string& path) {
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  if (!cv::imwrite(path, bgr)) return absl::InternalError(absl::StrCat("cannot write PNG ", path));
  return absl::OkStatus();
}

cv::Mat ContactSheet(const std::vector<cv::Mat>& frames, const std::vector<std::string>& captions,
                     int columns, int cell_size) {
  const int strip = 54;
  const int rows = (static_cast<int>(frames.size()) + columns - 1) / columns;
  cv::Mat sheet(rows * (cell_size + strip), columns * cell_size, CV_8UC3, cv::Scalar(255, 255, 255));
  for (size_t i = 0; i < frames.size(); ++i) {
    const int x = static_cast<int>(i % columns) * cell_size, y = static_cast<int>(i / columns) * (cell_size + strip);
    cv::Mat cell;
    cv::resize(frames[i], cell, cv::Size(cell_size, cell_size), 0, 0, cv::INTER_AREA);
    cell.copyTo(sheet(cv::Rect(x, y, cell_size, cell_size)));
    // Wrap the caption into the strip below the frame.
    const std::string& text = i < captions.size() ? captions[i] : "";
    const double font = 0.33;
    const int max_chars = static_cast<int>(cell_size / 6.0);
    std::vector<std::string> lines(1);
    for (absl::string_view w : absl::StrSplit(text, ' ')) {
      if (!lines.back().empty() && static_cast<int>(lines.back().size() + w.size()) + 1 > max_chars) lines.emplace_back();
      absl::StrAppend(&lines.back(), lines.back().empty() ? "" : " ", w);
    }
    for (size_t l = 0; l < lines.size() && l < 5; ++l) {
      cv::putText(sheet, lines[l], cv::Point(x + 3, y + cell_size + 11 + static_cast<int>(l) * 10),
                  cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(20, 20, 20), 1, cv::LINE_AA);
    }
  }
  return sheet;
}

}  // namespace viper::env
