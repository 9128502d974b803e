#include "captioner_service/image_input.h"

#include <cstdint>
#include <exception>
#include <vector>

#include "absl/strings/str_cat.h"
#include "opencv2/core.hpp"
#include "opencv2/imgcodecs.hpp"

namespace viper::captioner_service {
namespace {

uint32_t BigEndian32(absl::string_view b, size_t at) {
  return (uint32_t{static_cast<unsigned char>(b[at])} << 24) |
         (uint32_t{static_cast<unsigned char>(b[at + 1])} << 16) |
         (uint32_t{static_cast<unsigned char>(b[at + 2])} << 8) |
         uint32_t{static_cast<unsigned char>(b[at + 3])};
}

uint32_t BigEndian16(absl::string_view b, size_t at) {
  return (uint32_t{static_cast<unsigned char>(b[at])} << 8) |
         uint32_t{static_cast<unsigned char>(b[at + 1])};
}

constexpr absl::string_view kPngSignature("\x89PNG\r\n\x1a\n", 8);

absl::Status CheckDimensions(int64_t width, int64_t height, const ImageLimits& limits,
                             absl::string_view field) {
  if (width <= 0 || height <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, " is ", width, "x", height, " (width and height must be positive)"));
  }
  if (width > limits.max_width || height > limits.max_height) {
    return absl::InvalidArgumentError(absl::StrCat(field, " is ", width, "x", height,
                                                   ", over the server's limit of ",
                                                   limits.max_width, "x", limits.max_height));
  }
  return absl::OkStatus();
}

absl::StatusOr<ImageHeader> ReadJpegHeader(absl::string_view b, absl::string_view field) {
  size_t pos = 2;
  while (pos + 4 <= b.size()) {
    if (static_cast<unsigned char>(b[pos]) != 0xFF) break;
    const unsigned char marker = static_cast<unsigned char>(b[pos + 1]);
    if (marker == 0xFF) {  // fill byte before a marker
      ++pos;
      continue;
    }
    // Standalone markers carry no length.
    if (marker == 0x01 || (marker >= 0xD0 && marker <= 0xD8)) {
      pos += 2;
      continue;
    }
    const size_t length = BigEndian16(b, pos + 2);
    if (length < 2) break;
    const bool is_sof =
        marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (is_sof) {
      if (pos + 9 > b.size()) break;
      return ImageHeader{"JPEG", BigEndian16(b, pos + 7), BigEndian16(b, pos + 5)};
    }
    if (marker == 0xDA || marker == 0xD9) break;  // scan data or end before any frame header
    pos += 2 + length;
  }
  return absl::InvalidArgumentError(
      absl::StrCat(field, " is a JPEG without a readable frame header (truncated or corrupt)"));
}

}  // namespace

absl::StatusOr<ImageHeader> ReadImageHeader(absl::string_view bytes, absl::string_view field) {
  if (bytes.empty()) return absl::InvalidArgumentError(absl::StrCat(field, " is empty"));
  if (bytes.size() >= kPngSignature.size() &&
      bytes.substr(0, kPngSignature.size()) == kPngSignature) {
    // The first chunk must be IHDR: length(4) "IHDR" width(4) height(4).
    if (bytes.size() < 24 || bytes.substr(12, 4) != "IHDR") {
      return absl::InvalidArgumentError(
          absl::StrCat(field, " is a PNG without a readable IHDR chunk (truncated or corrupt)"));
    }
    return ImageHeader{"PNG", BigEndian32(bytes, 16), BigEndian32(bytes, 20)};
  }
  if (bytes.size() >= 3 && static_cast<unsigned char>(bytes[0]) == 0xFF &&
      static_cast<unsigned char>(bytes[1]) == 0xD8 &&
      static_cast<unsigned char>(bytes[2]) == 0xFF) {
    return ReadJpegHeader(bytes, field);
  }
  return absl::InvalidArgumentError(
      absl::StrCat(field, " is not a PNG or JPEG file (unknown signature, ", bytes.size(),
                   " bytes); send PNG, JPEG or raw RGB"));
}

absl::StatusOr<Image> DecodeEncodedImage(absl::string_view bytes, const ImageLimits& limits,
                                         absl::string_view field) {
  absl::StatusOr<ImageHeader> header = ReadImageHeader(bytes, field);
  if (!header.ok()) return header.status();
  if (absl::Status s = CheckDimensions(header->width, header->height, limits,
                                       absl::StrCat(field, " (", header->format, ")"));
      !s.ok()) {
    return s;
  }
  cv::Mat decoded;
  try {
    // imdecode only reads the buffer; the const_cast is for cv::Mat's constructor.
    const cv::Mat buffer(1, static_cast<int>(bytes.size()), CV_8UC1,
                         const_cast<char*>(bytes.data()));
    decoded = cv::imdecode(buffer, cv::IMREAD_COLOR);
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, " (", header->format, ") cannot be decoded: ", e.what()));
  }
  if (decoded.empty() || decoded.type() != CV_8UC3) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, " (", header->format, ", ", header->width, "x", header->height,
                     ") cannot be decoded (truncated or corrupt data)"));
  }
  // EXIF orientation may swap the sides, so check what came out too.
  if (absl::Status s = CheckDimensions(decoded.cols, decoded.rows, limits, field);
      !s.ok()) {
    return s;
  }
  Image out;
  out.width = decoded.cols;
  out.height = decoded.rows;
  out.rgb.resize(static_cast<size_t>(out.width) * out.height * 3);
  char* dst = out.rgb.data();
  for (int y = 0; y < decoded.rows; ++y) {
    const unsigned char* src = decoded.ptr<unsigned char>(y);
    for (int x = 0; x < decoded.cols; ++x, src += 3, dst += 3) {
      // OpenCV decodes to BGR.
      dst[0] = static_cast<char>(src[2]);
      dst[1] = static_cast<char>(src[1]);
      dst[2] = static_cast<char>(src[0]);
    }
  }
  return out;
}

absl::StatusOr<Image> DecodeImage(const v1::Image& image, const ImageLimits& limits,
                                  absl::string_view field) {
  switch (image.data_case()) {
    case v1::Image::kRaw: {
      const v1::RawImage& raw = image.raw();
      const std::string raw_field = absl::StrCat(field, ".raw");
      if (absl::Status s = CheckDimensions(raw.width(), raw.height(), limits, raw_field); !s.ok()) {
        return s;
      }
      const int64_t expected = int64_t{raw.width()} * raw.height() * 3;
      if (static_cast<int64_t>(raw.rgb().size()) != expected) {
        return absl::InvalidArgumentError(absl::StrCat(
            raw_field, ".rgb has ", raw.rgb().size(), " bytes, expected width*height*3 = ",
            raw.width(), "*", raw.height(), "*3 = ", expected));
      }
      return Image{raw.width(), raw.height(), raw.rgb()};
    }
    case v1::Image::kEncoded:
      return DecodeEncodedImage(image.encoded(), limits, absl::StrCat(field, ".encoded"));
    case v1::Image::DATA_NOT_SET:
      break;
  }
  return absl::InvalidArgumentError(absl::StrCat(field, " has neither encoded nor raw set"));
}

}  // namespace viper::captioner_service
