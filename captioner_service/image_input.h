// Turns a wire image (encoded PNG/JPEG or raw RGB) into a validated captioner_service::Image. Encoded
// images have their dimensions read from the file header and checked before decoding, so a small
// file that claims to be huge cannot make the server allocate gigabytes.
#pragma once

#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "captioner_service/captioner.h"
#include "proto/captioner.pb.h"

namespace viper::captioner_service {

// The wire messages (package viper.captioner.v1).
namespace v1 = ::viper::captioner::v1;

struct ImageLimits {
  int max_width = 2048;
  int max_height = 2048;
};

struct ImageHeader {
  const char* format = "";  // "PNG" or "JPEG"
  int64_t width = 0;
  int64_t height = 0;
};

// Reads format and dimensions from a PNG IHDR or a JPEG SOF marker; INVALID_ARGUMENT for
// anything else (`field` names the input in messages).
absl::StatusOr<ImageHeader> ReadImageHeader(absl::string_view bytes, absl::string_view field);

// Decodes PNG/JPEG bytes after checking the header's dimensions; INVALID_ARGUMENT naming
// `field` when the bytes are not an image within `limits`.
absl::StatusOr<Image> DecodeEncodedImage(absl::string_view bytes, const ImageLimits& limits,
                                         absl::string_view field);

// Validates and decodes `image`; every error is INVALID_ARGUMENT naming `field`
// (e.g. "images[3].raw.rgb").
absl::StatusOr<Image> DecodeImage(const v1::Image& image, const ImageLimits& limits,
                                  absl::string_view field);

}  // namespace viper::captioner_service
