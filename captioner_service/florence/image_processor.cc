#include "captioner_service/florence/image_processor.h"

#include <filesystem>
#include <fstream>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "captioner_service/florence/bicubic_resample.h"
#include "nlohmann/json.hpp"

namespace viper::captioner_service {

using nlohmann::json;

absl::StatusOr<ImageProcessorConfig> LoadImageProcessorConfig(const std::string& folder) {
  ImageProcessorConfig config;
  const std::string path = folder + "/preprocessor_config.json";
  if (!std::filesystem::exists(path)) return config;
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  json j = json::parse(ss.str(), nullptr, false);
  if (j.is_discarded() || !j.is_object()) return absl::InvalidArgumentError(absl::StrCat(path, ": not a JSON object"));
  auto read_size = [&](const char* key) -> absl::Status {
    if (!j.contains(key)) return absl::OkStatus();
    const json& s = j[key];
    if (s.is_number_integer()) {
      config.height = config.width = s.get<int>();
    } else if (s.is_object() && s.contains("height") && s.contains("width") && s["height"].is_number_integer() &&
               s["width"].is_number_integer()) {
      config.height = s["height"].get<int>();
      config.width = s["width"].get<int>();
    } else {
      return absl::InvalidArgumentError(
          absl::StrCat(path, ": field '", key, "' must be an integer or {height, width} integers"));
    }
    return absl::OkStatus();
  };
  if (absl::Status s = read_size("size"); !s.ok()) return s;
  if (absl::Status s = read_size("crop_size"); !s.ok()) return s;
  if (config.height < 8 || config.height > 4096 || config.width < 8 || config.width > 4096) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": size ", config.width, "x", config.height,
                                                   " out of range (8 to 4096 a side)"));
  }
  for (const auto& [key, target] : {std::pair<const char*, std::array<float, 3>*>{"image_mean", &config.mean},
                                    {"image_std", &config.std}}) {
    if (!j.contains(key)) continue;
    if (!j[key].is_array() || j[key].size() != 3) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": field '", key, "' must be a list of 3 numbers"));
    }
    for (int c = 0; c < 3; ++c) (*target)[c] = j[key][c].get<float>();
  }
  return config;
}

absl::Status WriteImageProcessorConfig(const ImageProcessorConfig& config, const std::string& folder) {
  json j = {{"image_processor_type", "CLIPImageProcessor"},
            {"processor_class", "Florence2Processor"},
            {"do_resize", true},
            {"do_center_crop", false},
            {"do_rescale", true},
            {"rescale_factor", 1.0 / 255},
            {"do_normalize", true},
            {"resample", 3},  // PIL bicubic
            {"size", {{"height", config.height}, {"width", config.width}}},
            {"crop_size", {{"height", config.height}, {"width", config.width}}},
            {"image_mean", config.mean},
            {"image_std", config.std}};
  std::ofstream out(folder + "/preprocessor_config.json");
  out << j.dump(2) << "\n";
  if (!out) return absl::InternalError(absl::StrCat("cannot write ", folder, "/preprocessor_config.json"));
  return absl::OkStatus();
}

absl::StatusOr<torch::Tensor> PreprocessImages(const std::vector<const Image*>& images,
                                               const ImageProcessorConfig& config) {
  auto out = torch::empty({static_cast<int64_t>(images.size()), 3, config.height, config.width}, torch::kFloat32);
  if (absl::Status st = PreprocessImagesInto(images, config, out); !st.ok()) return st;
  return out;
}

absl::Status PreprocessImagesInto(const std::vector<const Image*>& images, const ImageProcessorConfig& config,
                                  torch::Tensor out) {
  const int h = config.height, w = config.width;
  if (out.dim() != 4 || out.size(0) != static_cast<int64_t>(images.size()) || out.size(1) != 3 || out.size(2) != h ||
      out.size(3) != w || out.scalar_type() != torch::kFloat32) {
    return absl::InvalidArgumentError(absl::StrCat("PreprocessImagesInto: output ", out.toString(), " ",
                                                   c10::str(out.sizes()), " for ", images.size(), " images of ", w,
                                                   "x", h, " (width x height)"));
  }
  // In float32 and in HF's order: x / 255, then (x - mean) / std; a table of the 256 values per
  // channel, computed that way, is the same result at a lookup per pixel.
  float normalised[3][256];
  for (int ch = 0; ch < 3; ++ch) {
    const float mean = static_cast<float>(config.mean[ch]), stdv = static_cast<float>(config.std[ch]);
    for (int v = 0; v < 256; ++v) normalised[ch][v] = (static_cast<float>(v) / 255.0f - mean) / stdv;
  }
  torch::Tensor dst = out.is_contiguous() ? out : torch::empty_like(out, torch::MemoryFormat::Contiguous);
  float* base = dst.data_ptr<float>();
  const size_t plane = static_cast<size_t>(h) * w;
  for (size_t i = 0; i < images.size(); ++i) {
    const Image& img = *images[i];
    if (img.width <= 0 || img.height <= 0 ||
        img.rgb.size() != static_cast<size_t>(img.width) * img.height * 3) {
      return absl::InvalidArgumentError(absl::StrCat("image ", i, ": ", img.width, "x", img.height, " with ",
                                                     img.rgb.size(), " bytes is not RGB8"));
    }
    const auto* src = reinterpret_cast<const uint8_t*>(img.rgb.data());
    std::vector<uint8_t> resized;
    if (img.width != w || img.height != h) resized = ResizeBicubicPil(src, img.width, img.height, 3, w, h);
    const uint8_t* hwc = resized.empty() ? src : resized.data();
    // HWC uint8 -> CHW float, normalised.
    float* chw = base + i * 3 * plane;
    for (size_t p = 0; p < plane; ++p) {
      for (int ch = 0; ch < 3; ++ch) chw[ch * plane + p] = normalised[ch][hwc[p * 3 + ch]];
    }
  }
  if (!dst.is_same(out)) out.copy_(dst);
  return absl::OkStatus();
}

}  // namespace viper::captioner_service
