#include "captioner_service/florence/bicubic_resample.h"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <stdexcept>

namespace viper::captioner_service {

namespace {

// Fixed-point fraction bits of the weights: products of a byte and a weight, summed over the
// kernel, must stay within 32 bits.
constexpr int kPrecisionBits = 32 - 8 - 2;

double Cubic(double x) {
  constexpr double a = -0.5;
  x = std::fabs(x);
  if (x < 1.0) return ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0;
  if (x < 2.0) return (((x - 5.0) * x + 8.0) * x - 4.0) * a;
  return 0.0;
}

// For each output index: the first source index and the integer weights of the source pixels it
// reads (at most `taps`).
struct Kernel {
  int taps = 0;
  std::vector<int> first, count;
  std::vector<int32_t> weights;  // out_size x taps
};

Kernel MakeKernel(int in_size, int out_size) {
  const double scale = static_cast<double>(in_size) / out_size;
  const double filter_scale = std::max(scale, 1.0);  // widen the kernel only when shrinking
  const double support = 2.0 * filter_scale;
  Kernel k;
  k.taps = static_cast<int>(std::ceil(support)) * 2 + 1;
  k.first.resize(out_size);
  k.count.resize(out_size);
  k.weights.assign(static_cast<size_t>(out_size) * k.taps, 0);
  std::vector<double> w(k.taps);
  for (int o = 0; o < out_size; ++o) {
    const double center = (o + 0.5) * scale;
    // Truncation toward zero, as Pillow's int cast does.
    const int lo = std::max(static_cast<int>(center - support + 0.5), 0);
    const int hi = std::min(static_cast<int>(center + support + 0.5), in_size);
    const int n = hi - lo;
    assert(n <= k.taps);
    double total = 0.0;
    for (int x = 0; x < n; ++x) total += (w[x] = Cubic((x + lo - center + 0.5) / filter_scale));
    for (int x = 0; x < n; ++x) {
      const double v = total != 0.0 ? w[x] / total : 0.0;
      k.weights[static_cast<size_t>(o) * k.taps + x] = static_cast<int32_t>(
          v < 0 ? -0.5 + v * (1 << kPrecisionBits) : 0.5 + v * (1 << kPrecisionBits));
    }
    k.first[o] = lo;
    k.count[o] = n;
  }
  return k;
}

// Sums carry 0.5 for rounding; int32 holds them, since the weights sum to 1 << kPrecisionBits.
uint8_t Clip8(int32_t v) {
  if (v <= 0) return 0;
  return static_cast<uint8_t>(std::min(v >> kPrecisionBits, 255));
}

// The two separable passes, each over 8-bit interleaved images.
// C > 0: a channel count known at compile time (RGB), so the accumulators stay in registers.
template <int C>
void ResizeHorizontalImpl(const uint8_t* in, int in_w, int h, int c, int out_w, uint8_t* out) {
  const Kernel k = MakeKernel(in_w, out_w);
  const int channels = C > 0 ? C : c;
  std::vector<int32_t> acc(channels);
  for (int y = 0; y < h; ++y) {
    const uint8_t* row = in + static_cast<size_t>(y) * in_w * channels;
    uint8_t* dst = out + static_cast<size_t>(y) * out_w * channels;
    for (int x = 0; x < out_w; ++x) {
      const int32_t* w = &k.weights[static_cast<size_t>(x) * k.taps];
      const uint8_t* src = row + static_cast<size_t>(k.first[x]) * channels;
      if constexpr (C == 3) {
        int32_t r = int32_t{1} << (kPrecisionBits - 1), g = r, b = r;
        for (int t = 0; t < k.count[x]; ++t, src += 3) {
          r += src[0] * w[t];
          g += src[1] * w[t];
          b += src[2] * w[t];
        }
        dst[x * 3] = Clip8(r);
        dst[x * 3 + 1] = Clip8(g);
        dst[x * 3 + 2] = Clip8(b);
      } else {
        std::fill(acc.begin(), acc.end(), int32_t{1} << (kPrecisionBits - 1));
        for (int t = 0; t < k.count[x]; ++t) {
          for (int ch = 0; ch < channels; ++ch) acc[ch] += src[t * channels + ch] * w[t];
        }
        for (int ch = 0; ch < channels; ++ch) dst[x * channels + ch] = Clip8(acc[ch]);
      }
    }
  }
}

void ResizeHorizontal(const uint8_t* in, int in_w, int h, int c, int out_w, uint8_t* out) {
  if (c == 3) return ResizeHorizontalImpl<3>(in, in_w, h, c, out_w, out);
  ResizeHorizontalImpl<0>(in, in_w, h, c, out_w, out);
}

void ResizeVertical(const uint8_t* in, int w, int in_h, int c, int out_h, uint8_t* out) {
  const Kernel k = MakeKernel(in_h, out_h);
  const size_t row_bytes = static_cast<size_t>(w) * c;
  std::vector<int32_t> acc(row_bytes);
  for (int y = 0; y < out_h; ++y) {
    const int32_t* wt = &k.weights[static_cast<size_t>(y) * k.taps];
    std::fill(acc.begin(), acc.end(), int32_t{1} << (kPrecisionBits - 1));
    // Row by row, so the inner loop runs over contiguous bytes (and vectorises).
    for (int t = 0; t < k.count[y]; ++t) {
      const uint8_t* src = in + (k.first[y] + t) * row_bytes;
      const int32_t wv = wt[t];
      for (size_t i = 0; i < row_bytes; ++i) acc[i] += src[i] * wv;
    }
    uint8_t* dst = out + y * row_bytes;
    for (size_t i = 0; i < row_bytes; ++i) dst[i] = Clip8(acc[i]);
  }
}

}  // namespace

std::vector<uint8_t> ResizeBicubicPil(const uint8_t* pixels, int in_w, int in_h, int channels,
                                      int out_w, int out_h) {
  if (in_w <= 0 || in_h <= 0 || out_w <= 0 || out_h <= 0 || channels <= 0) {
    throw std::invalid_argument("ResizeBicubicPil: sizes and channels must be positive");
  }
  const size_t c = channels;
  // Horizontal first, then vertical, each only when that axis changes (Pillow's order: the
  // 8-bit rounding in between makes the order visible).
  std::vector<uint8_t> wide;
  const uint8_t* src = pixels;
  if (out_w != in_w) {
    wide.resize(static_cast<size_t>(out_w) * in_h * c);
    ResizeHorizontal(pixels, in_w, in_h, channels, out_w, wide.data());
    src = wide.data();
  }
  if (out_h == in_h)
    return src == pixels ? std::vector<uint8_t>(pixels, pixels + in_w * in_h * c) : wide;
  std::vector<uint8_t> out(static_cast<size_t>(out_w) * out_h * c);
  ResizeVertical(src, out_w, in_h, channels, out_h, out.data());
  return out;
}

}  // namespace viper::captioner_service
