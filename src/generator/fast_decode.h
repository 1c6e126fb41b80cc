// Packed decoding: the generator's per-token steps on the CPU without LibTorch's per-op overhead, with the
// decoder's weights in fp32, fp16 or int8 (sample.weights).
//
// Why. At batch 1 a decoding step is a chain of matrix-vector products: each step streams every weight of the
// base decoder, the domain's head decoders and their output projections (about 120 MB at the paper's scale in
// fp32) and the condition's cross-attention keys/values, and does a few FLOPs per byte. The LibTorch module path
// adds several hundred small ops per step (each a dispatch, an allocation and, with 2 threads, a parallel
// region) and grows its KV cache by concatenation. Here one step is a fixed sequence of fused kernels over
// preallocated buffers:
//   - every Linear is a PackedLinear: y = W x + b for the few rows of a step, AVX2/FMA (F16C for fp16) dot
//     products with fp32 accumulation, four outputs by up to three rows per inner loop so that each weight is
//     loaded once per step, prefetched 8 kB ahead, the outputs split over LibTorch's intra-op threads
//     (parallel::chunks: LibTorch's own pool, no second one spinning beside it). The residual add and the GELU
//     are fused into the output loop.
//   - weight formats: fp32 (the parameters themselves, no copy), fp16 (IEEE half, converted exactly back to
//     fp32 by F16C) and int8 (symmetric, one fp32 scale per output row: w = scale * q, q in [-127, 127]; the
//     activations rounded to int16 with one scale per row, the products summed exactly in int32 lanes).
//   - the self-attention keys/values live in buffers sized for the whole generation; the condition's
//     cross-attention keys/values are stored once per condition row (own part streams share them, and each key
//     row is loaded once for the parts' queries), in fp32 with fp32 weights and in fp16 otherwise; the softmax
//     takes a vectorised exp.
//   - each head's input embedding is a table [K + 3, d]: the projected codebook (Linear(c, d) of every code) and
//     the three special vectors, so a step looks one row up instead of projecting a code.
// The first pass (SOS and the decoder prefix) still runs through the modules, which fill the module cache;
// the packed state starts from it, so a prefix costs one batched pass, and only the per-token steps change.
//
// Numerics. fp32 computes the same function as the modules with another summation order (logits within 1e-5 of
// their spread): the tokens are the same unless a draw sits within that of a boundary. fp16 and int8 round the
// weights (relative errors up to 5e-4 and 4e-3 per weight); the tests bound the logits' deviation (5e-3 and 5e-2
// of their spread), and docs/speed.md gives their effect on Tables 1-3.
//
// Applies to the cross-attention architecture on the CPU in float32 with the KV cache; generation falls back to
// the modules elsewhere (prefix_lm, CUDA, use_cache false, sample.fast false).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <torch/types.h>

#include "generator/condition_encoder.h"
#include "generator/decoder.h"

namespace ude2::generator {

enum class WeightFormat { fp32, fp16, int8 };

// "fp32" | "fp16" | "int8" (UserError naming `key` otherwise).
WeightFormat weight_format(const std::string& name, const std::string& key = "sample.weights");
const char* weight_format_name(WeightFormat f);

// y = W x + b over rows of x, W [out, in] in one of the formats.
class PackedLinear {
 public:
  enum class Epilogue { store, add, gelu };  // y = Wx + b | y += Wx + b | y = gelu(Wx + b) (exact, erf)
  PackedLinear() = default;
  PackedLinear(const torch::Tensor& weight, const torch::Tensor& bias, WeightFormat format);
  // x: rows x `in` floats (W's columns; row stride in), y: rows x out() floats (row stride out()).
  void apply(const float* x, int64_t rows, float* y, Epilogue e = Epilogue::store) const;
  int64_t out() const { return out_; }
  size_t weight_bytes() const;  // bytes of W and b read by one apply

 private:
  int64_t in_ = 0, out_ = 0;
  WeightFormat format_ = WeightFormat::fp32;
  torch::Tensor keep_;  // fp32: the parameter (contiguous), read in place
  const float* w32_ = nullptr;
  std::vector<uint16_t> w16_;  // fp16 bits
  std::vector<int8_t> w8_;
  std::vector<float> scale_;  // int8: per output row
  std::vector<float> bias_;
};

struct PackedNorm {
  std::vector<float> weight, bias;
  double eps = 1e-5;
};

struct PackedLayer {
  bool norm_first = true;
  bool cross = true;
  int64_t heads = 1;
  PackedLinear q, k, v, o;  // self-attention
  PackedLinear cq, co;      // cross-attention queries and output (its keys/values come from the memory)
  PackedLinear ff_in, ff_out;
  PackedNorm norm1, norm2, norm3;
  size_t weight_bytes() const;
};

struct PackedHead {
  std::string key;
  int64_t codebook_size = 0;
  torch::Tensor table;  // [K + 3, d] fp32: projected codebook, then SOS, EOS, PAD
  std::vector<PackedLayer> layers;
  bool final_norm = false;
  PackedNorm norm;
  PackedLinear output;  // d -> K + 3
};

// The packed weights of one domain's heads (and the base decoder), in one format.
struct PackedDecoder {
  WeightFormat format = WeightFormat::fp32;
  int64_t d_model = 0;
  std::vector<PackedLayer> base;
  std::vector<PackedHead> heads;  // in the order of `keys`
  bool own_streams = true;
  // Each parameter or buffer read (packed_sources), with its version counter at packing time.
  std::vector<std::pair<torch::Tensor, int64_t>> sources;
  // Whether `now` (packed_sources of the decoder now) are the same tensors, unchanged since packing: false
  // once one was changed in place (an optimizer step, a checkpoint load) or replaced (moved to another device).
  bool current(const std::vector<torch::Tensor>& now) const;
  // Bytes of weights one token step reads (every linear of the base decoder, the heads and the outputs).
  size_t weight_bytes_per_step() const;
};

// Whether packed decoding can run `decoder` (the cross-attention architecture) on `device`.
bool packed_decoding_supported(const HierarchicalDecoderImpl& decoder, const torch::Device& device);

// The parameters and buffers that packing the heads `keys` reads.
std::vector<torch::Tensor> packed_sources(HierarchicalDecoderImpl& decoder, const std::vector<std::string>& keys);

// Pack the decoder for the heads `keys` (the parts of one domain, lead part first). UserError when unsupported.
std::shared_ptr<PackedDecoder> pack_decoder(HierarchicalDecoderImpl& decoder, const std::vector<std::string>& keys,
                                            WeightFormat format);

// The state of one generation: per-layer key/value buffers, the condition's keys/values and scratch.
class PackedDecoding {
 public:
  // Take over from the module cache after the first pass (`cache.length` positions), for `steps` more
  // positions at most. position_terms: decoder.position_terms(memory, first position, steps) [1 or B, steps, d].
  PackedDecoding(std::shared_ptr<const PackedDecoder> weights, const EncoderOutput& memory, const DecoderCache& cache,
                 const torch::Tensor& position_terms, int64_t steps);
  // One token step: ids[i] [B] (int64, CPU) of head i -> logits [B, K + 3] of each head.
  std::vector<torch::Tensor> step(const std::vector<torch::Tensor>& ids);
  // Bytes one step reads: weights, and the keys/values of the cross- and self-attention (the latter at the
  // current length).
  size_t weight_bytes() const { return weights_->weight_bytes_per_step(); }
  size_t cache_bytes() const;

 private:
  struct LayerState {
    std::vector<float> k, v;           // self: [rows, H, capacity, dh]
    std::vector<float> ck, cv;         // cross, fp32: [B, H, L, dh]
    std::vector<uint16_t> ck16, cv16;  // cross, fp16
  };
  void run_layer(const PackedLayer& layer, LayerState& state, float* x, int64_t rows);
  void self_attention(LayerState& state, int64_t rows);
  void cross_attention(LayerState& state, int64_t rows);
  LayerState take(const LayerCache& cache, int64_t rows);

  std::shared_ptr<const PackedDecoder> weights_;
  int64_t b_ = 0, d_ = 0, heads_ = 1, dh_ = 0, length_ = 0, capacity_ = 0, memory_length_ = 0, step_ = 0;
  int64_t base_rows_ = 0;
  bool half_memory_ = false;
  std::vector<uint8_t> memory_allowed_;  // [B, L]
  torch::Tensor positions_;              // [1 or B, steps, d]
  std::vector<LayerState> base_;
  std::vector<std::vector<LayerState>> heads_state_;
  std::vector<float> x_, h_, q_, k_new_, v_new_, a_, f_, head_x_;  // scratch
};

}  // namespace ude2::generator
