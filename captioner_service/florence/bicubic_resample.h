// Bicubic resize with Pillow's semantics, which is what Hugging Face's Florence-2 / CLIP image
// processors run (PIL `Image.resize(size, BICUBIC)`): Keys cubic with a = -0.5, and when shrinking
// the kernel is widened by the scale factor, so every source pixel contributes (antialiasing).
// OpenCV's INTER_CUBIC (a = -0.75, a fixed 4-tap kernel) drops thin lines when shrinking 300 -> 96:
// a fork's tines fall between the taps. Fixed-point weights and an 8-bit intermediate image, as
// Pillow does, so results agree with it to the byte in most pixels.
#pragma once

#include <cstdint>
#include <vector>

namespace viper::captioner_service {

// Resizes an interleaved 8-bit image of `channels` channels from in_w x in_h to out_w x out_h.
// All sizes must be positive; `pixels` holds in_w * in_h * channels bytes.
std::vector<uint8_t> ResizeBicubicPil(const uint8_t* pixels, int in_w, int in_h, int channels,
                                      int out_w, int out_h);

}  // namespace viper::captioner_service
