#include "generator/fast_decode.h"

#include <c10/util/Half.h>
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <stdexcept>

#if defined(__x86_64__)
#include <immintrin.h>
#define UDE2_X86 1
#define UDE2_AVX2 __attribute__((target("avx2,fma,f16c")))
#endif

#include "core/cpu.h"
#include "core/error.h"
#include "core/parallel.h"

namespace ude2::generator {

namespace {

using Epilogue = PackedLinear::Epilogue;

// The one question every kernel asks (core/cpu.h): whether to run its AVX2 path.
bool use_avx2() { return cpu::isa() == cpu::Isa::avx2; }

inline float gelu(float x) { return 0.5f * x * (1.0f + std::erf(x * 0.70710678118654752f)); }

inline float finish(float sum, int64_t o, const float* scale, const float* bias) {
  return (scale ? sum * scale[o] : sum) + bias[o];
}

inline void store(float v, float* y, Epilogue e) {
  if (e == Epilogue::add) *y += v;
  else if (e == Epilogue::gelu) *y = gelu(v);
  else *y = v;
}

inline float to_float(float w) { return w; }
inline float to_float(uint16_t w) { return c10::detail::fp16_ieee_to_fp32_value(w); }
inline float to_float(int8_t w) { return static_cast<float>(w); }

// Outputs [o0, o1) for every row, portable.
template <class W>
void block_scalar(const W* w, int64_t in, const float* x, int64_t rows, int64_t o0, int64_t o1, const float* scale,
                  const float* bias, float* y, int64_t ldy, Epilogue e) {
  for (int64_t o = o0; o < o1; ++o) {
    const W* wo = w + o * in;
    for (int64_t r = 0; r < rows; ++r) {
      const float* xr = x + r * in;
      float s = 0;
      for (int64_t i = 0; i < in; ++i) s += to_float(wo[i]) * xr[i];
      store(finish(s, o, scale, bias), y + r * ldy + o, e);
    }
  }
}

#ifdef UDE2_X86
// Bytes ahead of the weights being read that the tiles prefetch: one core's hardware prefetcher alone kept
// int8 weights at ~4.5 GB/s from memory against memcpy's ~9 (ude2-bench-generator kernels).
// 8 kB ahead brought it to ~7.8 (1, 2, 4 and 8 kB measured).
constexpr int kPrefetch = 8192;

UDE2_AVX2 inline float hsum(__m256 v) {
  __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  s = _mm_add_ps(s, _mm_movehl_ps(s, s));
  s = _mm_add_ss(s, _mm_movehdup_ps(s));
  return _mm_cvtss_f32(s);
}

UDE2_AVX2 inline __m256 load8(const float* w) { return _mm256_loadu_ps(w); }
UDE2_AVX2 inline __m256 load8(const uint16_t* w) {
  return _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(w)));
}
UDE2_AVX2 inline __m256 load8(const int8_t* w) {
  return _mm256_cvtepi32_ps(_mm256_cvtepi8_epi32(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(w))));
}

// J outputs from o by R rows from x (in % 8 == 0): each weight vector is loaded once for the R rows.
template <int R, int J, class W>
UDE2_AVX2 void tile(const W* w, int64_t in, const float* x, int64_t o, const float* scale, const float* bias, float* y,
                    int64_t ldy, Epilogue e) {
  __m256 acc[R][J];
  for (int r = 0; r < R; ++r)
    for (int j = 0; j < J; ++j) acc[r][j] = _mm256_setzero_ps();
  const W* wo = w + o * in;
  for (int64_t i = 0; i < in; i += 8) {
    __m256 xv[R];
    for (int r = 0; r < R; ++r) xv[r] = _mm256_loadu_ps(x + r * in + i);
    for (int j = 0; j < J; ++j) {
      _mm_prefetch(reinterpret_cast<const char*>(wo + j * in + i) + kPrefetch, _MM_HINT_T0);
      const __m256 wv = load8(wo + j * in + i);
      for (int r = 0; r < R; ++r) acc[r][j] = _mm256_fmadd_ps(wv, xv[r], acc[r][j]);
    }
  }
  for (int r = 0; r < R; ++r)
    for (int j = 0; j < J; ++j) store(finish(hsum(acc[r][j]), o + j, scale, bias), y + r * ldy + o + j, e);
}

template <int R, class W>
UDE2_AVX2 void rows_avx2(const W* w, int64_t in, const float* x, int64_t o0, int64_t o1, const float* scale,
                         const float* bias, float* y, int64_t ldy, Epilogue e) {
  int64_t o = o0;
  for (; o + 4 <= o1; o += 4) tile<R, 4>(w, in, x, o, scale, bias, y, ldy, e);
  for (; o < o1; ++o) tile<R, 1>(w, in, x, o, scale, bias, y, ldy, e);
}

template <class W>
UDE2_AVX2 void block_avx2(const W* w, int64_t in, const float* x, int64_t rows, int64_t o0, int64_t o1,
                          const float* scale, const float* bias, float* y, int64_t ldy, Epilogue e) {
  int64_t r = 0;
  for (; r + 3 <= rows; r += 3) rows_avx2<3>(w, in, x + r * in, o0, o1, scale, bias, y + r * ldy, ldy, e);
  if (rows - r == 2) rows_avx2<2>(w, in, x + r * in, o0, o1, scale, bias, y + r * ldy, ldy, e);
  if (rows - r == 1) rows_avx2<1>(w, in, x + r * in, o0, o1, scale, bias, y + r * ldy, ldy, e);
}

// int8 weights by int16 activations (in % 16 == 0): vpmaddwd sums pairs of exact int16 products into int32
// lanes (a lane holds in / 8 products of at most 127 * 16383: no overflow for in <= 8192); the lanes are summed
// in fp32 and scaled by the weight row's and the activation row's scales.
template <int R, int J>
UDE2_AVX2 void tile_i8(const int8_t* w, int64_t in, const int16_t* x, const float* xscale, int64_t o,
                       const float* scale, const float* bias, float* y, int64_t ldy, Epilogue e) {
  __m256i acc[R][J];
  for (int r = 0; r < R; ++r)
    for (int j = 0; j < J; ++j) acc[r][j] = _mm256_setzero_si256();
  const int8_t* wo = w + o * in;
  for (int64_t i = 0; i < in; i += 16) {
    __m256i xv[R];
    for (int r = 0; r < R; ++r) xv[r] = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(x + r * in + i));
    for (int j = 0; j < J; ++j) {
      _mm_prefetch(reinterpret_cast<const char*>(wo + j * in + i) + kPrefetch, _MM_HINT_T0);
      const __m256i wv = _mm256_cvtepi8_epi16(_mm_loadu_si128(reinterpret_cast<const __m128i*>(wo + j * in + i)));
      for (int r = 0; r < R; ++r) acc[r][j] = _mm256_add_epi32(acc[r][j], _mm256_madd_epi16(wv, xv[r]));
    }
  }
  for (int r = 0; r < R; ++r)
    for (int j = 0; j < J; ++j) {
      const float sum = hsum(_mm256_cvtepi32_ps(acc[r][j]));
      store(sum * xscale[r] * scale[o + j] + bias[o + j], y + r * ldy + o + j, e);
    }
}

template <int R>
UDE2_AVX2 void rows_i8(const int8_t* w, int64_t in, const int16_t* x, const float* xscale, int64_t o0, int64_t o1,
                       const float* scale, const float* bias, float* y, int64_t ldy, Epilogue e) {
  int64_t o = o0;
  for (; o + 4 <= o1; o += 4) tile_i8<R, 4>(w, in, x, xscale, o, scale, bias, y, ldy, e);
  for (; o < o1; ++o) tile_i8<R, 1>(w, in, x, xscale, o, scale, bias, y, ldy, e);
}

UDE2_AVX2 void block_i8(const int8_t* w, int64_t in, const int16_t* x, const float* xscale, int64_t rows, int64_t o0,
                        int64_t o1, const float* scale, const float* bias, float* y, int64_t ldy, Epilogue e) {
  int64_t r = 0;
  for (; r + 3 <= rows; r += 3) rows_i8<3>(w, in, x + r * in, xscale + r, o0, o1, scale, bias, y + r * ldy, ldy, e);
  if (rows - r == 2) rows_i8<2>(w, in, x + r * in, xscale + r, o0, o1, scale, bias, y + r * ldy, ldy, e);
  if (rows - r == 1) rows_i8<1>(w, in, x + r * in, xscale + r, o0, o1, scale, bias, y + r * ldy, ldy, e);
}

// x [n] (n % 16 == 0) -> int16 q = round(x / scale) with scale = max |x| / 16383 (1 when x is all zero).
UDE2_AVX2 float quantize_i16_avx2(const float* x, int64_t n, int16_t* q) {
  const __m256 abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fffffff));
  __m256 top = _mm256_setzero_ps();
  for (int64_t i = 0; i < n; i += 8) top = _mm256_max_ps(top, _mm256_and_ps(_mm256_loadu_ps(x + i), abs_mask));
  __m128 t = _mm_max_ps(_mm256_castps256_ps128(top), _mm256_extractf128_ps(top, 1));
  t = _mm_max_ps(t, _mm_movehl_ps(t, t));
  t = _mm_max_ss(t, _mm_movehdup_ps(t));
  const float m = _mm_cvtss_f32(t);
  const float scale = m > 0 ? m / 16383.0f : 1.0f;
  const __m256 inv = _mm256_set1_ps(1.0f / scale);
  for (int64_t i = 0; i < n; i += 16) {
    const __m256i a = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(x + i), inv));  // round to nearest even
    const __m256i b = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(x + i + 8), inv));
    const __m256i packed = _mm256_permute4x64_epi64(_mm256_packs_epi32(a, b), 0xD8);  // undo the lane interleave
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(q + i), packed);
  }
  return scale;
}

// a . b over n floats, b in fp32 or fp16.
template <class W>
UDE2_AVX2 float dot_avx2(const float* a, const W* b, int64_t n) {
  __m256 s0 = _mm256_setzero_ps(), s1 = _mm256_setzero_ps();
  int64_t i = 0;
  for (; i + 16 <= n; i += 16) {
    s0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i), load8(b + i), s0);
    s1 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i + 8), load8(b + i + 8), s1);
  }
  for (; i + 8 <= n; i += 8) s0 = _mm256_fmadd_ps(_mm256_loadu_ps(a + i), load8(b + i), s0);
  float s = hsum(_mm256_add_ps(s0, s1));
  for (; i < n; ++i) s += a[i] * to_float(b[i]);
  return s;
}
// y += a * b[0 .. n)
template <class W>
UDE2_AVX2 void axpy_avx2(float a, const W* b, float* y, int64_t n) {
  const __m256 av = _mm256_set1_ps(a);
  int64_t i = 0;
  for (; i + 8 <= n; i += 8) _mm256_storeu_ps(y + i, _mm256_fmadd_ps(av, load8(b + i), _mm256_loadu_ps(y + i)));
  for (; i < n; ++i) y[i] += a * to_float(b[i]);
}
UDE2_AVX2 void to_half_avx2(const float* x, uint16_t* y, int64_t n) {
  int64_t i = 0;
  for (; i + 8 <= n; i += 8)
    _mm_storeu_si128(reinterpret_cast<__m128i*>(y + i),
                     _mm256_cvtps_ph(_mm256_loadu_ps(x + i), _MM_FROUND_TO_NEAREST_INT));
  for (; i < n; ++i) y[i] = c10::detail::fp16_ieee_from_fp32_value(x[i]);
}

// e^x for 8 floats: x = n ln 2 + r with |r| <= ln 2 / 2, e^r by Cephes' degree-5 minimax polynomial (relative
// error ~1e-7), 2^n through the exponent bits; x below -87.3 (a masked score, -inf) gives 0.
UDE2_AVX2 inline __m256 exp8(__m256 x) {
  const __m256 tiny = _mm256_cmp_ps(x, _mm256_set1_ps(-87.3f), _CMP_LT_OQ);
  x = _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-87.3f)), _mm256_set1_ps(88.3f));
  const __m256 n = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), x);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), r);
  __m256 y = _mm256_set1_ps(1.9875691500e-4f);
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(1.3981999507e-3f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(8.3334519073e-3f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(4.1665795894e-2f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(1.6666665459e-1f));
  y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(5.0000001201e-1f));
  y = _mm256_fmadd_ps(y, _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.0f)));
  const __m256i bits = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
  return _mm256_andnot_ps(tiny, _mm256_mul_ps(y, _mm256_castsi256_ps(bits)));
}

// G queries (G <= 4) over the same `len` keys/values (rows of dh floats or halves, dh % 8 == 0): out[g] =
// softmax(q[g].k / sqrt(dh)) v over the allowed keys (allowed null: all). Each key and value row is loaded and
// converted once for the G queries. p: G * len floats of scratch (len rounded up to 8).
template <class KV>
UDE2_AVX2 void attend_avx2(const float* const* q, int64_t group, const KV* k, const KV* v, const uint8_t* allowed,
                           int64_t len, int64_t dh, float scale, float* const* out, float* p) {
  const int64_t stride = (len + 7) / 8 * 8;
  const float neg = -std::numeric_limits<float>::infinity();
  for (int64_t m = 0; m < len; ++m) {
    if (allowed && !allowed[m]) {
      for (int64_t g = 0; g < group; ++g) p[g * stride + m] = neg;
      continue;
    }
    const KV* km = k + m * dh;
    __m256 acc[4] = {_mm256_setzero_ps(), _mm256_setzero_ps(), _mm256_setzero_ps(), _mm256_setzero_ps()};
    for (int64_t c = 0; c < dh; c += 8) {
      const __m256 kv = load8(km + c);
      for (int64_t g = 0; g < group; ++g) acc[g] = _mm256_fmadd_ps(_mm256_loadu_ps(q[g] + c), kv, acc[g]);
    }
    for (int64_t g = 0; g < group; ++g) p[g * stride + m] = hsum(acc[g]) * scale;
  }
  for (int64_t g = 0; g < group; ++g) {
    float* pg = p + g * stride;
    for (int64_t m = len; m < stride; ++m) pg[m] = neg;
    __m256 top = _mm256_set1_ps(neg);
    for (int64_t m = 0; m < stride; m += 8) top = _mm256_max_ps(top, _mm256_loadu_ps(pg + m));
    __m128 t = _mm_max_ps(_mm256_castps256_ps128(top), _mm256_extractf128_ps(top, 1));
    t = _mm_max_ps(t, _mm_movehl_ps(t, t));
    t = _mm_max_ss(t, _mm_movehdup_ps(t));
    const __m256 mx = _mm256_set1_ps(_mm_cvtss_f32(t));
    __m256 sum = _mm256_setzero_ps();
    for (int64_t m = 0; m < stride; m += 8) {
      const __m256 e = exp8(_mm256_sub_ps(_mm256_loadu_ps(pg + m), mx));
      _mm256_storeu_ps(pg + m, e);
      sum = _mm256_add_ps(sum, e);
    }
    const __m256 inv = _mm256_set1_ps(1.0f / hsum(sum));
    for (int64_t m = 0; m < stride; m += 8) _mm256_storeu_ps(pg + m, _mm256_mul_ps(_mm256_loadu_ps(pg + m), inv));
    for (int64_t c = 0; c < dh; c += 8) _mm256_storeu_ps(out[g] + c, _mm256_setzero_ps());
  }
  for (int64_t m = 0; m < len; ++m) {
    if (allowed && !allowed[m]) continue;
    const KV* vm = v + m * dh;
    for (int64_t c = 0; c < dh; c += 8) {
      const __m256 vv = load8(vm + c);
      for (int64_t g = 0; g < group; ++g)
        _mm256_storeu_ps(out[g] + c,
                         _mm256_fmadd_ps(_mm256_set1_ps(p[g * stride + m]), vv, _mm256_loadu_ps(out[g] + c)));
    }
  }
}
#endif

template <class W>
float dot(const float* a, const W* b, int64_t n) {
#ifdef UDE2_X86
  if (use_avx2()) return dot_avx2(a, b, n);
#endif
  float s = 0;
  for (int64_t i = 0; i < n; ++i) s += a[i] * to_float(b[i]);
  return s;
}

template <class W>
void axpy(float a, const W* b, float* y, int64_t n) {
#ifdef UDE2_X86
  if (use_avx2()) return axpy_avx2(a, b, y, n);
#endif
  for (int64_t i = 0; i < n; ++i) y[i] += a * to_float(b[i]);
}

template <class KV>
void attend(const float* const* q, int64_t group, const KV* k, const KV* v, const uint8_t* allowed, int64_t len,
            int64_t dh, float scale, float* const* out, std::vector<float>& p) {
  p.resize(static_cast<size_t>(group * ((len + 7) / 8 * 8)));
#ifdef UDE2_X86
  if (use_avx2() && dh % 8 == 0 && group <= 4)
    return attend_avx2(q, group, k, v, allowed, len, dh, scale, out, p.data());
#endif
  for (int64_t g = 0; g < group; ++g) {
    float top = -std::numeric_limits<float>::infinity();
    for (int64_t m = 0; m < len; ++m) {
      if (allowed && !allowed[m]) continue;
      p[m] = dot(q[g], k + m * dh, dh) * scale;
      top = std::max(top, p[m]);
    }
    float sum = 0;
    for (int64_t m = 0; m < len; ++m)
      if (!allowed || allowed[m]) sum += (p[m] = std::exp(p[m] - top));
    std::fill(out[g], out[g] + dh, 0.0f);
    for (int64_t m = 0; m < len; ++m)
      if (!allowed || allowed[m]) axpy(p[m] / sum, v + m * dh, out[g], dh);
  }
}

void to_half(const float* x, uint16_t* y, int64_t n) {
#ifdef UDE2_X86
  if (use_avx2()) return to_half_avx2(x, y, n);
#endif
  for (int64_t i = 0; i < n; ++i) y[i] = c10::detail::fp16_ieee_from_fp32_value(x[i]);
}

template <class W>
void linear(const W* w, int64_t in, int64_t out, const float* x, int64_t rows, const float* scale, const float* bias,
            float* y, Epilogue e) {
  const size_t bytes_per_row = static_cast<size_t>(in) * sizeof(W);
  // Chunks of at least 64 kB of weights: a parallel region costs a few microseconds.
  const int64_t grain = std::max<int64_t>(4, static_cast<int64_t>((64 << 10) / std::max<size_t>(bytes_per_row, 1)));
  parallel::chunks(out, grain, [&](int64_t o0, int64_t o1) {
  // Chunks start on a multiple of 4 outputs where they can, so the 4-wide tiles stay whole.
#ifdef UDE2_X86
    if (use_avx2() && in % 8 == 0) return block_avx2(w, in, x, rows, o0, o1, scale, bias, y, out, e);
#endif
    block_scalar(w, in, x, rows, o0, o1, scale, bias, y, out, e);
  });
}

std::vector<float> to_vector(const torch::Tensor& t) {
  const auto c = t.detach().to(torch::kCPU, torch::kFloat32).contiguous();
  return std::vector<float>(c.data_ptr<float>(), c.data_ptr<float>() + c.numel());
}

void layer_norm(const PackedNorm& n, float* x, int64_t rows, int64_t d, float* out) {
  for (int64_t r = 0; r < rows; ++r) {
    const float* xr = x + r * d;
    double mean = 0;
    for (int64_t i = 0; i < d; ++i) mean += xr[i];
    mean /= static_cast<double>(d);
    double var = 0;
    for (int64_t i = 0; i < d; ++i) var += (xr[i] - mean) * (xr[i] - mean);
    var /= static_cast<double>(d);
    const float inv = static_cast<float>(1.0 / std::sqrt(var + n.eps));
    const float m = static_cast<float>(mean);
    float* o = out + r * d;
    for (int64_t i = 0; i < d; ++i) o[i] = (xr[i] - m) * inv * n.weight[i] + n.bias[i];
  }
}

PackedNorm pack_norm(const torch::nn::LayerNorm& n) {
  PackedNorm p;
  p.weight = to_vector(n->weight);
  p.bias = to_vector(n->bias);
  p.eps = n->options.eps();
  return p;
}

PackedLinear pack_linear(const torch::nn::Linear& l, WeightFormat f) { return PackedLinear(l->weight, l->bias, f); }

PackedLayer pack_layer(const DecoderLayerImpl& layer, WeightFormat f) {
  PackedLayer p;
  p.norm_first = layer.norm_first();
  p.cross = layer.has_cross_attention();
  const auto& self = layer.self_attention();
  p.heads = self->heads();
  p.q = pack_linear(self->q(), f);
  p.k = pack_linear(self->k(), f);
  p.v = pack_linear(self->v(), f);
  p.o = pack_linear(self->o(), f);
  if (p.cross) {
    p.cq = pack_linear(layer.cross_attention()->q(), f);
    p.co = pack_linear(layer.cross_attention()->o(), f);
    p.norm2 = pack_norm(layer.norm2());
  }
  p.ff_in = pack_linear(layer.feed_forward()->expand(), f);
  p.ff_out = pack_linear(layer.feed_forward()->project(), f);
  p.norm1 = pack_norm(layer.norm1());
  p.norm3 = pack_norm(layer.norm3());
  return p;
}

}  // namespace

WeightFormat weight_format(const std::string& name, const std::string& key) {
  if (name == "fp32") return WeightFormat::fp32;
  if (name == "fp16") return WeightFormat::fp16;
  if (name == "int8") return WeightFormat::int8;
  throw UserError(key + " = " + quote(name) + ": expected fp32, fp16 or int8");
}

const char* weight_format_name(WeightFormat f) {
  switch (f) {
    case WeightFormat::fp16: return "fp16";
    case WeightFormat::int8: return "int8";
    default: return "fp32";
  }
}

PackedLinear::PackedLinear(const torch::Tensor& weight, const torch::Tensor& bias, WeightFormat format)
    : in_(weight.size(1)), out_(weight.size(0)), format_(format) {
  const auto w = weight.detach().to(torch::kCPU, torch::kFloat32).contiguous();
  bias_ = bias.defined() ? to_vector(bias) : std::vector<float>(static_cast<size_t>(out_), 0.0f);
  if (format == WeightFormat::fp32) {
    keep_ = w;
    w32_ = keep_.data_ptr<float>();
  } else if (format == WeightFormat::fp16) {
    const auto h = w.to(torch::kHalf).contiguous();
    w16_.resize(static_cast<size_t>(h.numel()));
    std::memcpy(w16_.data(), h.data_ptr<at::Half>(), w16_.size() * sizeof(uint16_t));
  } else {
    const auto scale = w.abs().amax(1) / 127.0;  // [out]
    const auto safe = torch::where(scale > 0, scale, torch::ones_like(scale));
    const auto q = torch::round(w / safe.unsqueeze(1)).clamp(-127, 127).to(torch::kInt8).contiguous();
    w8_.assign(q.data_ptr<int8_t>(), q.data_ptr<int8_t>() + q.numel());
    scale_ = to_vector(torch::where(scale > 0, scale, torch::zeros_like(scale)));
  }
}

size_t PackedLinear::weight_bytes() const {
  const size_t n = static_cast<size_t>(in_ * out_);
  const size_t per = format_ == WeightFormat::fp32 ? 4 : format_ == WeightFormat::fp16 ? 2 : 1;
  return n * per + bias_.size() * 4 + scale_.size() * 4;
}

void PackedLinear::apply(const float* x, int64_t rows, float* y, Epilogue e) const {
  if (rows <= 0 || out_ == 0) return;
  if (format_ == WeightFormat::fp32) return linear(w32_, in_, out_, x, rows, nullptr, bias_.data(), y, e);
  if (format_ == WeightFormat::fp16) return linear(w16_.data(), in_, out_, x, rows, nullptr, bias_.data(), y, e);
#ifdef UDE2_X86
  if (use_avx2() && in_ % 16 == 0 && in_ <= 8192) {
    // The activations to int16, one scale per row (14 bits: max |x| -> 16383; relative error <= 3e-5 of it).
    thread_local std::vector<int16_t> xq;
    thread_local std::vector<float> xs;
    xq.resize(static_cast<size_t>(rows * in_));
    xs.resize(static_cast<size_t>(rows));
    for (int64_t r = 0; r < rows; ++r) xs[r] = quantize_i16_avx2(x + r * in_, in_, xq.data() + r * in_);
    const int16_t* xqp = xq.data();
    const float* xsp = xs.data();
    const int64_t grain = std::max<int64_t>(4, (64 << 10) / std::max<int64_t>(in_, 1));
    parallel::chunks(out_, grain, [&](int64_t o0, int64_t o1) {
      block_i8(w8_.data(), in_, xqp, xsp, rows, o0, o1, scale_.data(), bias_.data(), y, out_, e);
    });
    return;
  }
#endif
  linear(w8_.data(), in_, out_, x, rows, scale_.data(), bias_.data(), y, e);
}

size_t PackedLayer::weight_bytes() const {
  size_t s = q.weight_bytes() + k.weight_bytes() + v.weight_bytes() + o.weight_bytes() + ff_in.weight_bytes() +
             ff_out.weight_bytes();
  if (cross) s += cq.weight_bytes() + co.weight_bytes();
  return s;
}

bool PackedDecoder::current(const std::vector<torch::Tensor>& now) const {
  if (now.size() != sources.size()) return false;
  for (size_t i = 0; i < now.size(); ++i)
    if (!now[i].is_same(sources[i].first) || now[i]._version() != sources[i].second) return false;
  return true;
}

std::vector<torch::Tensor> packed_sources(HierarchicalDecoderImpl& decoder, const std::vector<std::string>& keys) {
  std::vector<torch::Tensor> out;
  auto add = [&](torch::nn::Module& m) {
    for (const auto& t : m.parameters()) out.push_back(t);
    for (const auto& t : m.buffers()) out.push_back(t);
  };
  for (size_t l = 0; l < decoder.num_base_layers(); ++l) add(*decoder.base_layer(l));
  for (const auto& key : keys) add(*decoder.head(key));
  return out;
}

size_t PackedDecoder::weight_bytes_per_step() const {
  size_t s = 0;
  for (const auto& l : base) s += l.weight_bytes();
  for (const auto& h : heads) {
    for (const auto& l : h.layers) s += l.weight_bytes();
    s += h.output.weight_bytes();
  }
  return s;
}

bool packed_decoding_supported(const HierarchicalDecoderImpl& decoder, const torch::Device& device) {
  return device.is_cpu() && !decoder.prefix_lm();
}

std::shared_ptr<PackedDecoder> pack_decoder(HierarchicalDecoderImpl& decoder, const std::vector<std::string>& keys,
                                            WeightFormat format) {
  if (decoder.prefix_lm())
    throw UserError("packed decoding: the prefix_lm architecture is not supported (use sample.fast = false)");
  torch::NoGradGuard no_grad;
  auto p = std::make_shared<PackedDecoder>();
  p->format = format;
  p->own_streams = decoder.own_streams() && keys.size() > 1;
  for (const auto& t : packed_sources(decoder, keys))
    if (t.scalar_type() != torch::kFloat32 || !t.device().is_cpu())
      throw UserError("packed decoding: the decoder must be float32 on the CPU");
  for (size_t l = 0; l < decoder.num_base_layers(); ++l) {
    auto layer = decoder.base_layer(l);
    p->base.push_back(pack_layer(*layer, format));
  }
  for (const auto& key : keys) {
    auto head = decoder.head(key);
    PackedHead h;
    h.key = key;
    auto& emb = head->embedding;
    h.codebook_size = emb->vocabulary().codebook_size;
    const auto codes = emb->forward(torch::arange(emb->vocabulary().size()).unsqueeze(0)).squeeze(0);  // [K + 3, d]
    h.table = codes.to(torch::kFloat32).contiguous();
    for (size_t l = 0; l < head->layers->size(); ++l) {
      auto layer = head->layers->ptr<DecoderLayerImpl>(l);
      h.layers.push_back(pack_layer(*layer, format));
    }
    if (!head->final_norm.is_empty()) {
      h.final_norm = true;
      h.norm = pack_norm(head->final_norm);
    }
    h.output = pack_linear(head->output, format);
    p->d_model = h.table.size(1);
    p->heads.push_back(std::move(h));
  }
  for (const auto& t : packed_sources(decoder, keys)) p->sources.emplace_back(t, t._version());
  return p;
}

PackedDecoding::LayerState PackedDecoding::take(const LayerCache& cache, int64_t rows) {
  LayerState s;
  const int64_t h = heads_, dh = dh_;
  s.k.assign(static_cast<size_t>(rows * h * capacity_ * dh), 0.0f);
  s.v.assign(s.k.size(), 0.0f);
  const auto k = cache.self.k.to(torch::kFloat32).contiguous();  // [rows, H, length, dh]
  const auto v = cache.self.v.to(torch::kFloat32).contiguous();
  if (k.size(0) != rows || k.size(2) != length_)
    throw std::logic_error("packed decoding: the module cache has " + std::to_string(k.size(0)) + " rows of " +
                           std::to_string(k.size(2)) + " positions, expected " + std::to_string(rows) + " of " +
                           std::to_string(length_));
  for (int64_t r = 0; r < rows * h; ++r) {
    std::memcpy(s.k.data() + r * capacity_ * dh, k.data_ptr<float>() + r * length_ * dh, sizeof(float) * length_ * dh);
    std::memcpy(s.v.data() + r * capacity_ * dh, v.data_ptr<float>() + r * length_ * dh, sizeof(float) * length_ * dh);
  }
  if (cache.cross.k.defined()) {
    // The first B rows: own streams hold one copy of the memory's keys/values per part.
    const auto ck = cache.cross.k.narrow(0, 0, b_).to(torch::kFloat32).contiguous();  // [B, H, L, dh]
    const auto cv = cache.cross.v.narrow(0, 0, b_).to(torch::kFloat32).contiguous();
    if (half_memory_) {
      s.ck16.resize(static_cast<size_t>(ck.numel()));
      s.cv16.resize(static_cast<size_t>(cv.numel()));
      to_half(ck.data_ptr<float>(), s.ck16.data(), ck.numel());
      to_half(cv.data_ptr<float>(), s.cv16.data(), cv.numel());
    } else {
      s.ck.assign(ck.data_ptr<float>(), ck.data_ptr<float>() + ck.numel());
      s.cv.assign(cv.data_ptr<float>(), cv.data_ptr<float>() + cv.numel());
    }
  }
  return s;
}

PackedDecoding::PackedDecoding(std::shared_ptr<const PackedDecoder> weights, const EncoderOutput& memory,
                               const DecoderCache& cache, const torch::Tensor& position_terms, int64_t steps)
    : weights_(std::move(weights)) {
  const auto& w = *weights_;
  b_ = memory.memory.size(0);
  d_ = w.d_model;
  memory_length_ = memory.memory.size(1);
  const PackedLayer* any =
      !w.base.empty() ? &w.base.front() : (!w.heads.front().layers.empty() ? &w.heads.front().layers.front() : nullptr);
  heads_ = any ? any->heads : 1;
  dh_ = d_ / heads_;
  length_ = cache.length;
  capacity_ = length_ + steps;
  half_memory_ = w.format != WeightFormat::fp32;
  base_rows_ = w.own_streams ? static_cast<int64_t>(w.heads.size()) * b_ : b_;
  const auto mask = memory.mask.to(torch::kCPU, torch::kBool).contiguous();
  memory_allowed_.assign(mask.data_ptr<bool>(), mask.data_ptr<bool>() + mask.numel());
  positions_ = position_terms.to(torch::kCPU, torch::kFloat32).contiguous();
  for (size_t l = 0; l < w.base.size(); ++l) base_.push_back(take(cache.base.at(l), base_rows_));
  for (const auto& h : w.heads) {
    std::vector<LayerState> states;
    const auto& hc = cache.heads.at(h.key);
    for (size_t l = 0; l < h.layers.size(); ++l) states.push_back(take(hc.at(l), b_));
    heads_state_.push_back(std::move(states));
  }
  int64_t ff = 0;
  for (const auto& l : w.base) ff = std::max(ff, l.ff_in.out());
  for (const auto& h : w.heads)
    for (const auto& l : h.layers) ff = std::max(ff, l.ff_in.out());
  const auto n = static_cast<size_t>(base_rows_ * d_);
  x_.assign(n, 0.0f);
  h_.assign(n, 0.0f);
  q_.assign(n, 0.0f);
  a_.assign(n, 0.0f);
  k_new_.assign(n, 0.0f);
  v_new_.assign(n, 0.0f);
  f_.assign(static_cast<size_t>(base_rows_ * std::max<int64_t>(ff, 1)), 0.0f);
  head_x_.assign(static_cast<size_t>(b_ * d_), 0.0f);
}

size_t PackedDecoding::cache_bytes() const {
  size_t s = 0;
  auto add = [&](const LayerState& l, int64_t rows) {
    s += static_cast<size_t>(rows * heads_ * (length_ + 1) * dh_) * 2 * sizeof(float);
    s += (l.ck.size() + l.cv.size()) * sizeof(float) + (l.ck16.size() + l.cv16.size()) * sizeof(uint16_t);
  };
  for (const auto& l : base_) add(l, base_rows_);
  for (const auto& hs : heads_state_)
    for (const auto& l : hs) add(l, b_);
  return s;
}

void PackedDecoding::self_attention(LayerState& state, int64_t rows) {
  const int64_t h = heads_, dh = dh_, t = length_ + 1;
  const float scale = static_cast<float>(1.0 / std::sqrt(static_cast<double>(dh)));
  // The new position's keys/values into the buffers.
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t j = 0; j < h; ++j) {
      const int64_t at = ((r * h + j) * capacity_ + length_) * dh;
      std::memcpy(state.k.data() + at, k_new_.data() + r * d_ + j * dh, sizeof(float) * dh);
      std::memcpy(state.v.data() + at, v_new_.data() + r * d_ + j * dh, sizeof(float) * dh);
    }
  parallel::chunks(rows * h, 2, [&](int64_t begin, int64_t end) {
    std::vector<float> p;
    for (int64_t rh = begin; rh < end; ++rh) {
      const int64_t r = rh / h, j = rh % h;
      const float* q[1] = {q_.data() + r * d_ + j * dh};
      float* out[1] = {a_.data() + r * d_ + j * dh};
      attend(q, 1, state.k.data() + rh * capacity_ * dh, state.v.data() + rh * capacity_ * dh, nullptr, t, dh, scale,
             out, p);
    }
  });
}

void PackedDecoding::cross_attention(LayerState& state, int64_t rows) {
  const int64_t h = heads_, dh = dh_, len = memory_length_, b = b_;
  const int64_t group = rows / b;  // queries per memory row (own streams: one per part)
  const float scale = static_cast<float>(1.0 / std::sqrt(static_cast<double>(dh)));
  // Row r = g * B + i reads memory row i: the queries of the G parts that share a memory row go through its
  // keys/values together.
  parallel::chunks(b * h, 1, [&](int64_t begin, int64_t end) {
    std::vector<float> p;
    std::vector<const float*> q(4);
    std::vector<float*> out(4);
    for (int64_t ij = begin; ij < end; ++ij) {
      const int64_t i = ij / h, j = ij % h;
      const uint8_t* allowed = memory_allowed_.data() + i * len;
      const int64_t off = ij * len * dh;           // [B, H, L, dh]
      for (int64_t g0 = 0; g0 < group; g0 += 4) {  // up to 4 queries share each load of a key/value row
        const int64_t n = std::min<int64_t>(4, group - g0);
        for (int64_t g = 0; g < n; ++g) {
          q[g] = q_.data() + ((g0 + g) * b + i) * d_ + j * dh;
          out[g] = a_.data() + ((g0 + g) * b + i) * d_ + j * dh;
        }
        if (half_memory_)
          attend(q.data(), n, state.ck16.data() + off, state.cv16.data() + off, allowed, len, dh, scale, out.data(), p);
        else attend(q.data(), n, state.ck.data() + off, state.cv.data() + off, allowed, len, dh, scale, out.data(), p);
      }
    }
  });
}

void PackedDecoding::run_layer(const PackedLayer& layer, LayerState& state, float* x, int64_t rows) {
  const int64_t d = d_;
  if (layer.norm_first) {
    layer_norm(layer.norm1, x, rows, d, h_.data());
    layer.q.apply(h_.data(), rows, q_.data());
    layer.k.apply(h_.data(), rows, k_new_.data());
    layer.v.apply(h_.data(), rows, v_new_.data());
    self_attention(state, rows);
    layer.o.apply(a_.data(), rows, x, Epilogue::add);
    if (layer.cross) {
      layer_norm(layer.norm2, x, rows, d, h_.data());
      layer.cq.apply(h_.data(), rows, q_.data());
      cross_attention(state, rows);
      layer.co.apply(a_.data(), rows, x, Epilogue::add);
    }
    layer_norm(layer.norm3, x, rows, d, h_.data());
    layer.ff_in.apply(h_.data(), rows, f_.data(), Epilogue::gelu);
    layer.ff_out.apply(f_.data(), rows, x, Epilogue::add);
    return;
  }
  layer.q.apply(x, rows, q_.data());
  layer.k.apply(x, rows, k_new_.data());
  layer.v.apply(x, rows, v_new_.data());
  self_attention(state, rows);
  layer.o.apply(a_.data(), rows, x, Epilogue::add);
  layer_norm(layer.norm1, x, rows, d, x);
  if (layer.cross) {
    layer.cq.apply(x, rows, q_.data());
    cross_attention(state, rows);
    layer.co.apply(a_.data(), rows, x, Epilogue::add);
    layer_norm(layer.norm2, x, rows, d, x);
  }
  layer.ff_in.apply(x, rows, f_.data(), Epilogue::gelu);
  layer.ff_out.apply(f_.data(), rows, x, Epilogue::add);
  layer_norm(layer.norm3, x, rows, d, x);
}

std::vector<torch::Tensor> PackedDecoding::step(const std::vector<torch::Tensor>& ids) {
  const auto& w = *weights_;
  if (ids.size() != w.heads.size()) throw std::logic_error("packed decoding: one id tensor per head expected");
  if (length_ >= capacity_) throw std::logic_error("packed decoding: more steps than the buffers were sized for");
  const int64_t d = d_, b = b_;
  const int64_t prow = positions_.size(0);
  const float* pos = positions_.data_ptr<float>() + step_ * d;  // [P, steps, d]
  const int64_t pstride = positions_.size(1) * d;
  std::vector<const int64_t*> id(ids.size());
  std::vector<torch::Tensor> keep(ids.size());
  for (size_t p = 0; p < ids.size(); ++p) {
    keep[p] = ids[p].to(torch::kCPU, torch::kLong).contiguous();
    id[p] = keep[p].data_ptr<int64_t>();
  }
  // Inputs (the module's order of additions: own, embedding + terms; joint, the sum of the embeddings + terms).
  for (int64_t i = 0; i < b; ++i) {
    const float* term = pos + std::min(i, prow - 1) * pstride;
    if (w.own_streams) {
      for (size_t p = 0; p < w.heads.size(); ++p) {
        const float* e = w.heads[p].table.data_ptr<float>() + id[p][i] * d;
        float* xr = x_.data() + (static_cast<int64_t>(p) * b + i) * d;
        for (int64_t c = 0; c < d; ++c) xr[c] = e[c] + term[c];
      }
    } else {
      float* xr = x_.data() + i * d;
      const float* e0 = w.heads[0].table.data_ptr<float>() + id[0][i] * d;
      for (int64_t c = 0; c < d; ++c) xr[c] = e0[c];
      for (size_t p = 1; p < w.heads.size(); ++p) {
        const float* e = w.heads[p].table.data_ptr<float>() + id[p][i] * d;
        for (int64_t c = 0; c < d; ++c) xr[c] += e[c];
      }
      for (int64_t c = 0; c < d; ++c) xr[c] += term[c];
    }
  }
  for (size_t l = 0; l < w.base.size(); ++l) run_layer(w.base[l], base_[l], x_.data(), base_rows_);
  std::vector<torch::Tensor> logits;
  for (size_t p = 0; p < w.heads.size(); ++p) {
    const auto& head = w.heads[p];
    const float* from = x_.data() + (w.own_streams ? static_cast<int64_t>(p) * b * d : 0);
    std::copy(from, from + b * d, head_x_.begin());
    for (size_t l = 0; l < head.layers.size(); ++l) run_layer(head.layers[l], heads_state_[p][l], head_x_.data(), b);
    if (head.final_norm) layer_norm(head.norm, head_x_.data(), b, d, head_x_.data());
    auto out = torch::empty({b, head.output.out()}, torch::kFloat32);
    head.output.apply(head_x_.data(), b, out.data_ptr<float>());
    logits.push_back(out);
  }
  ++length_;
  ++step_;
  return logits;
}

}  // namespace ude2::generator
