// Modality encoders (paper 3.2): a batch of conditions -> states [B, T', c'] + mask, then an adapter to d.
//
// Per modality either a built-in encoder that trains from scratch or a pre-trained TorchScript file a user
// exported (CLIP's text tower, HuBERT, an MTR-like music encoder: scripts/export_encoders.py). The TorchScript
// contract, checked when the file is loaded (a UserError naming the file and the config key otherwise):
//   text:   forward(ids: Tensor[B, 77] int64 CLIP BPE ids) -> Tensor[B, 77, output_dim]  (last hidden states;
//           state t is valid up to the end-of-text id, CLIP's causal mask)
//   music,
//   speech: forward(waveform: Tensor[B, N] float32 mono 16 kHz, zero-padded; lengths: Tensor[B] int64 samples)
//           -> Tensor[B, T', output_dim] at `frame_rate` states per second (state t of clip b is valid while
//           t < ceil(lengths[b] * frame_rate / 16000))
// Built-in: text = word tokenizer (vocabulary built from the training captions, a file kept with the model)
// + transformer; music = the audio front end's frames (log-mel, MFCC, chroma, onset, beat at the motion frame
// rate) + conv + transformer; speech = 50 Hz log-mel + 2 convs + transformer (the second conv may stride).
// Frozen encoders run in eval mode without gradients. Speech can append a learned speaker token (num_speakers > 0;
// paper appendix b.3).
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <random>
#include <string>
#include <unordered_map>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/modules/dropout.h>
#include <torch/nn/modules/embedding.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/modules/normalization.h>
#include <torch/nn/modules/transformercoder.h>
#include <torch/script.h>

#include "core/config.h"
#include "data/dataset.h"
#include "encoders/audio_features.h"
#include "encoders/clip_bpe.h"
#include "encoders/feature_cache.h"
#include "encoders/word_tokenizer.h"

namespace ude2::encoders {

// What every condition encoder returns.
struct EncodedCondition {
  torch::Tensor states;  // [B, T', c'] float32
  torch::Tensor mask;    // [B, T'] bool, true = a real state (false = padding)
};

struct TransformerOptions {
  int64_t d_model = 256;      // width of the built-in encoder (its output c')
  int64_t layers = 4;         // transformer encoder layers
  int64_t heads = 4;          // attention heads
  int64_t ff_dim = 1024;      // feed-forward width
  double dropout = 0.1;       // dropout in the layers
  int64_t max_length = 1024;  // longest sequence (learned positions)
};

template <class V>
void describe(V& v, TransformerOptions& o) {
  v.field("d_model", o.d_model, config::in_range(8, 8192));
  v.field("layers", o.layers, config::in_range(0, 64));
  v.field("heads", o.heads, config::in_range(1, 64));
  v.renamed("ff", "ff_dim");
  v.field("ff_dim", o.ff_dim, config::in_range(8, 65536));
  v.field("dropout", o.dropout, config::in_range(0, 0.9));
  v.field("max_length", o.max_length, config::in_range(1, 100000));
}

struct TextEncoderOptions {
  std::string kind = "builtin";    // builtin (word tokenizer + transformer) or clip_torchscript
  std::string path;                // clip_torchscript: the TorchScript file
  std::string vocab;               // builtin: word vocabulary file (built from the training captions when missing);
                                   // clip_torchscript: the BPE merges ("" = default_clip_vocab())
  int64_t output_dim = 512;        // clip_torchscript: width c' the file returns (ViT-B/32: 512)
  int64_t max_words = 64;          // builtin: words per caption kept (with start/end)
  std::string caption = "random";  // which paraphrase: random (seeded) or first
  int64_t seed = 1;                // seed of the random caption choice
  bool frozen = false;             // no gradients into the encoder (TorchScript encoders are usually frozen)
  WordVocabOptions words;          // builtin: vocabulary rules
  TransformerOptions transformer;  // builtin: the encoder
};

template <class V>
void describe(V& v, WordVocabOptions& o) {
  v.field("min_count", o.min_count, config::at_least(1));
  v.field("max_size", o.max_size, config::at_least(0));
}

template <class V>
void describe(V& v, TextEncoderOptions& o) {
  v.field("kind", o.kind, config::one_of({"builtin", "clip_torchscript"}));
  v.field("path", o.path);
  v.field("vocab", o.vocab);
  v.field("output_dim", o.output_dim, config::in_range(1, 65536));
  v.field("max_words", o.max_words, config::in_range(2, 100000));
  v.field("caption", o.caption, config::one_of({"random", "first"}));
  v.field("seed", o.seed, config::at_least(0));
  v.field("frozen", o.frozen);
  v.section("words", o.words);
  v.section("transformer", o.transformer);
}

struct AudioEncoderOptions {
  std::string kind = "builtin";    // builtin or torchscript
  std::string path;                // torchscript: the TorchScript file
  int64_t output_dim = 768;        // torchscript: width c' the file returns (HuBERT base 768, large 1024)
  double frame_rate = 50.0;        // torchscript: states per second the file returns (HuBERT: 50)
  bool frozen = false;             // no gradients into the encoder
  int64_t num_speakers = 0;        // speech: append a learned speaker token (0: none)
  int64_t conv_kernel = 3;         // builtin: kernel of the two input convolutions
  int64_t conv_stride = 1;         // builtin: stride of the second convolution: states at frame rate / stride (the
                                   // transformers after it cost about 1/stride as much)
  std::string cache;               // folder of the front-end feature cache, and of a frozen TorchScript encoder's
                                   // outputs ("" = no cache)
  bool normalize_input = true;     // builtin: standardise each front-end channel by running statistics of the
                                   // training frames (log-mel dB and MFCC are in the hundreds; unscaled they made
                                   // the convolutions' gradients blow up)
  int64_t memory_cache_mb = 1024;  // builtin: keep the features of waveforms without a file (training windows) in
                                   // memory, keyed by a hash of the samples (0 = recompute every time)
  AudioFrontEndOptions front_end;  // builtin: features
  TransformerOptions transformer;  // builtin: the encoder
};

template <class V>
void describe(V& v, AudioEncoderOptions& o) {
  v.field("kind", o.kind, config::one_of({"builtin", "torchscript"}));
  v.field("path", o.path);
  v.field("output_dim", o.output_dim, config::in_range(1, 65536));
  v.field("frame_rate", o.frame_rate, config::greater_than(0));
  v.field("frozen", o.frozen);
  v.field("num_speakers", o.num_speakers, config::at_least(0));
  v.field("conv_kernel", o.conv_kernel, config::in_range(1, 31));
  v.field("conv_stride", o.conv_stride, config::in_range(1, 8));
  v.field("cache", o.cache);
  v.field("normalize_input", o.normalize_input);
  v.field("memory_cache_mb", o.memory_cache_mb, config::in_range(0, 1 << 20));
  v.section("front_end", o.front_end);
  v.section("transformer", o.transformer);
}

// The defaults of each modality's section.
AudioEncoderOptions default_music_options();   // 30 fps log-mel 80 + MFCC 20 + chroma + onset + beat
AudioEncoderOptions default_speech_options();  // 50 Hz log-mel 80 (n_fft 512, window 400, hop 320)

struct AdapterOptions {
  std::string kind = "linear";  // linear (below) | none: the states as the encoder gives them (the official
                                // condition encoder projects them itself; generator.encoder.architecture official)
  int64_t d = 512;              // output width (the generator's d)
  int64_t hidden = 0;           // 0: one Linear; > 0: Linear -> GELU -> Linear with this hidden width
  double dropout = 0.0;         // dropout before the output layer
  bool layer_norm = true;       // LayerNorm on the output
};

template <class V>
void describe(V& v, AdapterOptions& o) {
  v.field("kind", o.kind, config::one_of({"linear", "none"}));
  v.field("d", o.d, config::in_range(1, 65536));
  v.field("hidden", o.hidden, config::at_least(0));
  v.field("dropout", o.dropout, config::in_range(0, 0.9));
  v.field("layer_norm", o.layer_norm);
}

// The "encoders" config section: {"text": {...}, "music": {...}, "speech": {...}, "adapter": {...}}.
struct EncodersOptions {
  TextEncoderOptions text;
  AudioEncoderOptions music = default_music_options();
  AudioEncoderOptions speech = default_speech_options();
  AdapterOptions adapter;
};

template <class V>
void describe(V& v, EncodersOptions& o) {
  v.section("text", o.text);
  v.section("music", o.music);
  v.section("speech", o.speech);
  v.section("adapter", o.adapter);
}

// Cross-field rules of a parsed section (path given for torchscript, heads divide d_model, front end);
// UserError with the key path under `where` (e.g. "model.encoders").
void check(const EncodersOptions& o, const std::string& where);

// ----- the encoder interface

class ConditionEncoderImpl : public torch::nn::Module {
 public:
  // `caption`: text only; the paraphrase index (clamped to what a condition has), or -1 for the option's choice.
  virtual EncodedCondition forward(const std::vector<const Condition*>& batch, int64_t caption = -1) = 0;
  virtual int64_t output_dim() const = 0;  // c'
  virtual Domain domain() const = 0;
  virtual bool frozen() const = 0;
  // States per second when state t is the audio around t / frame_rate() s (the audio encoders); 0 when the
  // states do not follow time (text, and an audio encoder that appends a speaker token after them).
  virtual double frame_rate() const { return 0.0; }
  // Files that belong with the model (the word vocabulary), written into `dir`.
  virtual void save_assets(const std::string& dir) const {}
  // A frozen encoder stays in eval mode whatever its owner asks.
  void train(bool on = true) override;
};
using ConditionEncoder = std::shared_ptr<ConditionEncoderImpl>;

// ----- adapter

class AdapterImpl : public torch::nn::Module {
 public:
  AdapterImpl(int64_t in_dim, const AdapterOptions& o);
  torch::Tensor forward(const torch::Tensor& states);  // [B, T', c'] -> [B, T', d] (kind none: as given)
  int64_t out_dim() const { return options_.kind == "none" ? in_dim_ : options_.d; }

 private:
  AdapterOptions options_;
  int64_t in_dim_ = 0;
  torch::nn::Linear first{nullptr}, second{nullptr};
  torch::nn::Dropout dropout{nullptr};
  torch::nn::LayerNorm norm{nullptr};
};
TORCH_MODULE(Adapter);

// ----- built-in encoders

// Learned positions + transformer encoder layers over [B, T, d] with a padding mask (true = real).
class SequenceEncoderImpl : public torch::nn::Module {
 public:
  explicit SequenceEncoderImpl(const TransformerOptions& o);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& mask);

 private:
  TransformerOptions options_;
  torch::Tensor positions;  // [max_length, d]
  torch::nn::ModuleList layers{nullptr};
  torch::nn::LayerNorm norm{nullptr};
};
TORCH_MODULE(SequenceEncoder);

class BuiltinTextEncoderImpl : public ConditionEncoderImpl {
 public:
  BuiltinTextEncoderImpl(const TextEncoderOptions& o, WordTokenizer tokenizer);
  EncodedCondition forward(const std::vector<const Condition*>& batch, int64_t caption = -1) override;
  EncodedCondition encode_texts(const std::vector<std::string>& texts);
  int64_t output_dim() const override { return options_.transformer.d_model; }
  Domain domain() const override { return Domain::text; }
  bool frozen() const override { return options_.frozen; }
  void save_assets(const std::string& dir) const override;  // dir/words.txt
  const WordTokenizer& tokenizer() const { return tokenizer_; }

 private:
  TextEncoderOptions options_;
  WordTokenizer tokenizer_;
  std::mt19937_64 rng_;
  torch::nn::Embedding embedding{nullptr};
  SequenceEncoder encoder{nullptr};
};

class BuiltinAudioEncoderImpl : public ConditionEncoderImpl {
 public:
  BuiltinAudioEncoderImpl(Domain domain, const AudioEncoderOptions& o);
  EncodedCondition forward(const std::vector<const Condition*>& batch, int64_t caption = -1) override;
  // The front end's frames of one condition (from the cache when configured).
  torch::Tensor features(const Condition& c);
  int64_t output_dim() const override { return options_.transformer.d_model; }
  Domain domain() const override { return domain_; }
  bool frozen() const override { return options_.frozen; }
  double frame_rate() const override;  // front-end fps (STFT rate when 0) / conv_stride
  const FeatureCache* cache() const { return cache_.get(); }
  // Front-end frames [B, T, C] standardised by the running statistics (updated first when training).
  torch::Tensor normalize(const torch::Tensor& x, const torch::Tensor& mask);
  int64_t memory_hits() const { return memory_hits_; }

 private:
  Domain domain_;
  AudioEncoderOptions options_;
  std::unique_ptr<FeatureCache> cache_;
  std::mutex memory_mutex_;
  std::unordered_map<std::string, torch::Tensor> memory_;  // waveform hash -> frames
  int64_t memory_bytes_ = 0, memory_hits_ = 0;
  torch::Tensor input_mean, input_var, input_count;  // buffers [C], [C], [1] float64
  torch::nn::Conv1d conv1{nullptr}, conv2{nullptr};
  torch::nn::Embedding speaker{nullptr};
  SequenceEncoder encoder{nullptr};
};

// ----- TorchScript encoders

class TorchScriptEncoderImpl : public ConditionEncoderImpl {
 public:
  // Loads and checks the file against the contract above; `where` is the config key path of the section.
  TorchScriptEncoderImpl(Domain domain, const std::string& path, int64_t output_dim, double frame_rate, bool frozen,
                         const std::string& where, std::shared_ptr<const ClipTokenizer> clip = nullptr,
                         int64_t num_speakers = 0);
  EncodedCondition forward(const std::vector<const Condition*>& batch, int64_t caption = -1) override;
  // Direct calls with the contract's inputs.
  EncodedCondition encode_ids(const torch::Tensor& ids);
  EncodedCondition encode_waveforms(const torch::Tensor& waveform, const torch::Tensor& lengths);
  // Text: how forward picks a condition's caption (random with `seed`, or first).
  void set_caption_choice(const std::string& choice, int64_t seed);
  // Audio, frozen only: cache each condition's valid states [T'_b, c'] in `dir`, keyed by the content hash of
  // its audio file and of the TorchScript file (the outputs of a frozen encoder depend on nothing else).
  // A batch whose every condition hits is assembled from the cache (zero-padded to its longest row, mask
  // from the stored lengths); any miss runs the module on the whole batch and stores the missing rows.
  // Conditions without an audio_path are never cached.
  void set_output_cache(const std::string& dir);
  int64_t cache_hits() const { return cache_hits_; }
  int64_t cache_misses() const { return cache_misses_; }
  int64_t output_dim() const override { return output_dim_; }
  Domain domain() const override { return domain_; }
  bool frozen() const override { return frozen_; }
  double frame_rate() const override { return domain_ == Domain::text || speaker ? 0.0 : frame_rate_; }
  void train(bool on = true) override;

 private:
  torch::Tensor run(const std::vector<torch::jit::IValue>& inputs, const std::string& what);
  Domain domain_;
  std::string path_, where_;
  int64_t output_dim_;
  double frame_rate_;
  bool frozen_;
  std::shared_ptr<const ClipTokenizer> clip_;
  std::string caption_choice_ = "random";
  std::mt19937_64 rng_{1};
  std::string cache_dir_, module_hash_;
  int64_t cache_hits_ = 0, cache_misses_ = 0;
  torch::jit::Module module_;
  torch::nn::Embedding speaker{nullptr};
};

// ----- construction

// Build the encoder of one modality from its section. Text builtin: the vocabulary is read from
// options.text.vocab when that file exists, else built from `training_captions` (and written to
// options.text.vocab when it is set); UserError when neither is available. `where`: key path of the section.
ConditionEncoder make_text_encoder(const TextEncoderOptions& o, const std::string& where,
                                   const std::vector<std::string>& training_captions = {});
ConditionEncoder make_audio_encoder(Domain domain, const AudioEncoderOptions& o, const std::string& where);

// An encoder with its adapter: conditions -> [B, T', d].
class AdaptedEncoderImpl : public torch::nn::Module {
 public:
  AdaptedEncoderImpl(ConditionEncoder encoder, const AdapterOptions& adapter);
  EncodedCondition forward(const std::vector<const Condition*>& batch, int64_t caption = -1);
  ConditionEncoder encoder;
  Adapter adapter{nullptr};
};
TORCH_MODULE(AdaptedEncoder);

// The picked caption of a text condition: index `caption` (clamped), or random / first per `choice`.
const std::string& pick_caption(const Condition& c, int64_t caption, const std::string& choice, std::mt19937_64& rng);
// Waveforms of a batch: zero-padded [B, N_max] and lengths [B] (the audio is decoded when not loaded).
struct WaveBatch {
  torch::Tensor waveform;
  torch::Tensor lengths;
};
WaveBatch batch_waveforms(const std::vector<const Condition*>& batch);

}  // namespace ude2::encoders
