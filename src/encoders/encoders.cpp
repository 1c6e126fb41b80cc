#include "encoders/encoders.h"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "core/ops.h"
#include "io/audio.h"
#include "io/npy.h"

namespace ude2::encoders {

namespace {

std::string shape_of(const torch::Tensor& t) {
  std::string s = "[";
  for (int64_t i = 0; i < t.dim(); ++i) s += (i ? ", " : "") + std::to_string(t.size(i));
  return s + "]";
}

void validate_transformer(const TransformerOptions& t, const std::string& where) {
  if (t.d_model % t.heads != 0) {
    throw UserError(where + ".transformer: d_model " + std::to_string(t.d_model) + " is not divisible by heads " +
                    std::to_string(t.heads));
  }
}

torch::Device device_of(const torch::nn::Module& m) {
  for (const auto& p : m.parameters()) return p.device();
  return torch::kCPU;
}

}  // namespace

AudioEncoderOptions default_music_options() {
  AudioEncoderOptions o;
  o.output_dim = 768;
  o.frame_rate = 50.0;
  o.front_end.n_fft = 1024;
  o.front_end.hop_length = 160;
  o.front_end.n_mels = 80;
  o.front_end.fps = 30.0;
  o.front_end.features = {"log_mel", "mfcc", "chroma", "onset", "beat"};
  return o;
}

AudioEncoderOptions default_speech_options() {
  AudioEncoderOptions o;
  o.output_dim = 1024;  // HuBERT large
  o.frame_rate = 50.0;
  o.front_end.n_fft = 512;
  o.front_end.win_length = 400;  // 25 ms
  o.front_end.hop_length = 320;  // 20 ms: HuBERT's 50 Hz
  o.front_end.n_mels = 80;
  o.front_end.fps = 0.0;
  o.front_end.features = {"log_mel"};
  return o;
}

void check(const EncodersOptions& o, const std::string& where) {
  if (o.text.kind == "clip_torchscript" && o.text.path.empty())
    throw UserError(where + ".text.path: required when kind is clip_torchscript (the exported CLIP text tower)");
  if (o.text.kind == "builtin") validate_transformer(o.text.transformer, where + ".text");
  if (o.text.kind == "builtin" && o.text.max_words > o.text.transformer.max_length) {
    throw UserError(where + ".text.max_words " + std::to_string(o.text.max_words) + " exceeds transformer.max_length " +
                    std::to_string(o.text.transformer.max_length));
  }
  for (const auto& [name, a] :
       {std::pair<std::string, const AudioEncoderOptions*>{"music", &o.music}, {"speech", &o.speech}}) {
    const std::string at = where + "." + name;
    if (a->kind == "torchscript" && a->path.empty())
      throw UserError(at + ".path: required when kind is torchscript (the exported encoder)");
    if (name == "music" && a->num_speakers > 0)
      throw UserError(at + ".num_speakers: speaker tokens are for speech; set it to 0 for music");
    if (a->kind == "builtin") {
      validate_transformer(a->transformer, at);
      check(a->front_end, at + ".front_end");
    }
  }
}

// ----- adapter

AdapterImpl::AdapterImpl(int64_t in_dim, const AdapterOptions& o) : options_(o), in_dim_(in_dim) {
  if (o.kind == "none") return;
  first = register_module("first", torch::nn::Linear(in_dim, o.hidden > 0 ? o.hidden : o.d));
  if (o.hidden > 0) second = register_module("second", torch::nn::Linear(o.hidden, o.d));
  dropout = register_module("dropout", torch::nn::Dropout(o.dropout));
  if (o.layer_norm) norm = register_module("norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({o.d})));
}

torch::Tensor AdapterImpl::forward(const torch::Tensor& states) {
  if (options_.kind == "none") return states;
  torch::Tensor h;
  if (second) h = second(dropout(ops::gelu(first(states))));
  else h = first(dropout(states));
  return norm ? norm(h) : h;
}

// ----- sequence encoder

SequenceEncoderImpl::SequenceEncoderImpl(const TransformerOptions& o) : options_(o) {
  positions = register_parameter("positions", torch::randn({o.max_length, o.d_model}) * 0.02);
  layers = register_module("layers", torch::nn::ModuleList());
  for (int64_t i = 0; i < o.layers; ++i) {
    layers->push_back(torch::nn::TransformerEncoderLayer(torch::nn::TransformerEncoderLayerOptions(o.d_model, o.heads)
                                                             .dim_feedforward(o.ff_dim)
                                                             .dropout(o.dropout)
                                                             .activation(torch::kGELU)));
  }
  norm = register_module("norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({o.d_model})));
}

torch::Tensor SequenceEncoderImpl::forward(const torch::Tensor& x, const torch::Tensor& mask) {
  const int64_t t = x.size(1);
  if (t > options_.max_length) {
    throw UserError("sequence of " + std::to_string(t) + " steps is longer than the encoder's transformer.max_length " +
                    std::to_string(options_.max_length) + " (crop the condition or raise max_length)");
  }
  auto h = (x + positions.narrow(0, 0, t).unsqueeze(0)).transpose(0, 1);  // [T, B, d]
  const auto padding = mask.logical_not();
  for (const auto& layer : *layers) h = layer->as<torch::nn::TransformerEncoderLayer>()->forward(h, {}, padding);
  return norm(h.transpose(0, 1)) * mask.unsqueeze(-1).to(x.scalar_type());
}

// ----- helpers

void ConditionEncoderImpl::train(bool on) { torch::nn::Module::train(on && !frozen()); }

const std::string& pick_caption(const Condition& c, int64_t caption, const std::string& choice, std::mt19937_64& rng) {
  if (c.captions.empty()) throw UserError("text condition has no caption");
  const auto n = static_cast<int64_t>(c.captions.size());
  int64_t k = 0;
  if (caption >= 0) k = std::min(caption, n - 1);
  else if (choice == "random") k = std::uniform_int_distribution<int64_t>(0, n - 1)(rng);
  return c.captions[static_cast<size_t>(k)].text;
}

WaveBatch batch_waveforms(const std::vector<const Condition*>& batch) {
  std::vector<torch::Tensor> waves;
  int64_t longest = 1;
  for (const Condition* c : batch) {
    torch::Tensor w;
    if (c->waveform.defined() && c->waveform.numel() > 0) w = c->waveform;
    else if (!c->audio_path.empty()) w = io::decode_audio(c->audio_path, io::kAudioRate).samples;
    else throw UserError("audio condition has neither a waveform nor an audio file");
    if (w.dim() != 1) throw UserError("audio condition waveform must be [N], got " + shape_of(w));
    waves.push_back(w.to(torch::kFloat32));
    longest = std::max(longest, w.size(0));
  }
  WaveBatch out{torch::zeros({static_cast<int64_t>(batch.size()), longest}),
                torch::zeros({static_cast<int64_t>(batch.size())}, torch::kInt64)};
  for (size_t b = 0; b < waves.size(); ++b) {
    out.waveform[static_cast<int64_t>(b)].narrow(0, 0, waves[b].size(0)).copy_(waves[b]);
    out.lengths[static_cast<int64_t>(b)] = waves[b].size(0);
  }
  return out;
}

namespace {
// Append a speaker token (embedding of the condition's speaker; masked when unknown) to encoded states.
EncodedCondition append_speaker(EncodedCondition e, torch::nn::Embedding& table,
                                const std::vector<const Condition*>& batch, int64_t num_speakers) {
  const auto b = static_cast<int64_t>(batch.size());
  auto ids = torch::zeros({b}, torch::kInt64);
  auto known = torch::zeros({b, 1}, torch::kBool);
  for (int64_t i = 0; i < b; ++i) {
    const int64_t s = batch[static_cast<size_t>(i)]->speaker;
    if (s >= num_speakers) {
      throw UserError("speaker id " + std::to_string(s) + " is out of range: num_speakers is " +
                      std::to_string(num_speakers));
    }
    ids[i] = std::max<int64_t>(s, 0);
    known[i][0] = s >= 0;
  }
  const auto device = e.states.device();
  auto token = table(ids.to(device)).unsqueeze(1) * known.to(device).unsqueeze(-1).to(e.states.scalar_type());
  return {torch::cat({e.states, token}, 1), torch::cat({e.mask, known.to(device)}, 1)};
}
}  // namespace

// ----- built-in text

BuiltinTextEncoderImpl::BuiltinTextEncoderImpl(const TextEncoderOptions& o, WordTokenizer tokenizer)
    : options_(o), tokenizer_(std::move(tokenizer)), rng_(static_cast<uint64_t>(o.seed)) {
  validate_transformer(o.transformer, "text");
  embedding = register_module("embedding", torch::nn::Embedding(tokenizer_.size(), o.transformer.d_model));
  encoder = register_module("encoder", SequenceEncoder(o.transformer));
  if (o.frozen) {
    for (auto& p : parameters()) p.requires_grad_(false);
    torch::nn::Module::train(false);
  }
}

EncodedCondition BuiltinTextEncoderImpl::encode_texts(const std::vector<std::string>& texts) {
  std::optional<torch::NoGradGuard> no_grad;
  if (options_.frozen) no_grad.emplace();
  const auto batch = tokenizer_.encode_batch(texts, options_.max_words);
  const auto device = device_of(*this);
  const auto mask = batch.mask.to(device);
  const auto x = embedding(batch.ids.to(device));
  return {encoder(x, mask), mask};
}

EncodedCondition BuiltinTextEncoderImpl::forward(const std::vector<const Condition*>& batch, int64_t caption) {
  std::vector<std::string> texts;
  for (const Condition* c : batch) texts.push_back(pick_caption(*c, caption, options_.caption, rng_));
  return encode_texts(texts);
}

void BuiltinTextEncoderImpl::save_assets(const std::string& dir) const { tokenizer_.save(fs::join(dir, "words.txt")); }

// ----- built-in audio

BuiltinAudioEncoderImpl::BuiltinAudioEncoderImpl(Domain domain, const AudioEncoderOptions& o)
    : domain_(domain), options_(o) {
  const std::string where = domain_name(domain);
  check(o.front_end, where + ".front_end");
  validate_transformer(o.transformer, where);
  if (!o.cache.empty()) cache_ = std::make_unique<FeatureCache>(o.cache);
  const int64_t c = feature_channels(o.front_end), d = o.transformer.d_model, k = o.conv_kernel;
  if (k % 2 == 0) {
    throw UserError(where + ".conv_kernel: " + std::to_string(k) +
                    " is even; an odd kernel keeps the states aligned "
                    "with the frames");
  }
  if (o.normalize_input) {
    input_mean = register_buffer("input_mean", torch::zeros({c}, torch::kFloat64));
    input_var = register_buffer("input_var", torch::ones({c}, torch::kFloat64));
    input_count = register_buffer("input_count", torch::zeros({1}, torch::kFloat64));
  }
  conv1 = register_module("conv1", torch::nn::Conv1d(torch::nn::Conv1dOptions(c, d, k).padding(k / 2)));
  conv2 = register_module("conv2",
                          torch::nn::Conv1d(torch::nn::Conv1dOptions(d, d, k).padding(k / 2).stride(o.conv_stride)));
  if (o.num_speakers > 0) speaker = register_module("speaker", torch::nn::Embedding(o.num_speakers, d));
  encoder = register_module("encoder", SequenceEncoder(o.transformer));
  if (o.frozen) {
    for (auto& p : parameters()) p.requires_grad_(false);
    torch::nn::Module::train(false);
  }
}

torch::Tensor BuiltinAudioEncoderImpl::features(const Condition& c) {
  auto compute = [&] {
    torch::Tensor wave = c.waveform;
    if (!wave.defined() || wave.numel() == 0) {
      if (c.audio_path.empty())
        throw UserError(domain_name(domain_) + " condition has neither a waveform nor an audio file");
      wave = io::decode_audio(c.audio_path, static_cast<int>(options_.front_end.sample_rate)).samples;
    }
    return compute_features(wave, options_.front_end);
  };
  if (cache_ && !c.audio_path.empty() && fs::exists(c.audio_path))
    return cache_->get(c.audio_path, options_.front_end, compute).frames;
  const bool memo = options_.memory_cache_mb > 0 && c.audio_path.empty() && c.waveform.defined() &&
                    c.waveform.numel() > 0;
  if (!memo) return compute().frames;
  const auto wave = c.waveform.to(torch::kCPU, torch::kFloat32).contiguous();
  const std::string key = content_hash(std::string(static_cast<const char*>(wave.data_ptr()),
                                                   static_cast<size_t>(wave.numel()) * sizeof(float))) +
                          "-" + std::to_string(wave.numel());
  {
    std::lock_guard<std::mutex> lock(memory_mutex_);
    auto it = memory_.find(key);
    if (it != memory_.end()) {
      ++memory_hits_;
      return it->second;
    }
  }
  auto frames = compute().frames;
  const auto bytes = static_cast<int64_t>(frames.numel() * frames.element_size());
  std::lock_guard<std::mutex> lock(memory_mutex_);
  if (memory_bytes_ + bytes <= options_.memory_cache_mb * (int64_t{1} << 20)) {
    memory_.emplace(key, frames);
    memory_bytes_ += bytes;
  }
  return frames;
}

torch::Tensor BuiltinAudioEncoderImpl::normalize(const torch::Tensor& x, const torch::Tensor& mask) {
  if (!input_mean.defined()) return x;
  torch::NoGradGuard no_grad;
  if (is_training() && !options_.frozen) {
    // Merge the batch's real frames into the running mean and variance (Chan et al.'s pairwise update), so the
    // statistics are those of every training frame seen so far.
    // The buffers live on the module's device, where forward() has already moved x and the mask.
    const auto m = mask.to(torch::kFloat64).unsqueeze(-1);
    const auto xd = x.to(torch::kFloat64);
    const double n = m.sum().item<double>();
    if (n > 0) {
      const auto batch_mean = (xd * m).sum(std::vector<int64_t>{0, 1}) / n;
      const auto batch_var = ((xd - batch_mean).pow(2) * m).sum(std::vector<int64_t>{0, 1}) / n;
      const double count = input_count.item<double>(), total = count + n;
      const auto delta = batch_mean - input_mean;
      input_var.copy_((input_var * count + batch_var * n + delta.pow(2) * (count * n / total)) / total);
      input_mean.add_(delta * (n / total));
      input_count.fill_(total);
    }
  }
  return (x - input_mean.to(x.scalar_type())) * torch::rsqrt(input_var.to(x.scalar_type()) + 1e-5);
}

double BuiltinAudioEncoderImpl::frame_rate() const {
  if (speaker) return 0.0;
  const double fps = options_.front_end.fps > 0 ? options_.front_end.fps : stft_fps(options_.front_end);
  return fps / static_cast<double>(options_.conv_stride);
}

EncodedCondition BuiltinAudioEncoderImpl::forward(const std::vector<const Condition*>& batch, int64_t) {
  std::optional<torch::NoGradGuard> no_grad;
  if (options_.frozen) no_grad.emplace();
  std::vector<torch::Tensor> frames;
  int64_t longest = 1;
  for (const Condition* c : batch) {
    frames.push_back(features(*c));
    longest = std::max(longest, frames.back().size(0));
  }
  const auto b = static_cast<int64_t>(batch.size());
  const int64_t channels = feature_channels(options_.front_end);
  auto x = torch::zeros({b, longest, channels});
  auto mask = torch::zeros({b, longest}, torch::kBool);
  for (int64_t i = 0; i < b; ++i) {
    const auto& f = frames[static_cast<size_t>(i)];
    x[i].narrow(0, 0, f.size(0)).copy_(f);
    mask[i].narrow(0, 0, std::max<int64_t>(f.size(0), 1)).fill_(true);
  }
  const auto device = device_of(*this);
  x = x.to(device);
  mask = mask.to(device);
  // Padding is zeroed before each convolution so a clip's states do not depend on its batch neighbours.
  const auto m = mask.unsqueeze(1).to(x.scalar_type());
  x = normalize(x, mask);
  auto h = ops::gelu(conv1(x.transpose(1, 2) * m)) * m;
  h = ops::gelu(conv2(h));
  if (options_.conv_stride > 1) {
    // Output state t sees input frames around t * stride: it is real when that frame is. The conv gives
    // ceil(T / stride) states (odd kernel, padding kernel / 2), as many as this slice.
    mask = mask.slice(1, 0, longest, options_.conv_stride);
  }
  h = h * mask.unsqueeze(1).to(h.scalar_type());
  EncodedCondition out{encoder(h.transpose(1, 2), mask), mask};
  if (speaker) out = append_speaker(out, speaker, batch, options_.num_speakers);
  return out;
}

// ----- TorchScript

TorchScriptEncoderImpl::TorchScriptEncoderImpl(Domain domain, const std::string& path, int64_t output_dim,
                                               double frame_rate, bool frozen, const std::string& where,
                                               std::shared_ptr<const ClipTokenizer> clip, int64_t num_speakers)
    : domain_(domain), path_(path), where_(where), output_dim_(output_dim), frame_rate_(frame_rate), frozen_(frozen),
      clip_(std::move(clip)) {
  const std::string at = where_ + ".path: " + path_;
  if (!fs::exists(path_))
    throw UserError(at + ": no such file (a TorchScript encoder, see scripts/export_encoders.py)");
  try {
    module_ = torch::jit::load(path_);
  } catch (const c10::Error& e) {
    std::string msg = e.what_without_backtrace();
    msg = msg.substr(0, msg.find('\n'));
    throw UserError(at + ": not a TorchScript file torch::jit::load can read (" + msg + ")");
  }
  const bool text = domain_ == Domain::text;
  const std::string contract =
      text ? "forward(ids: Tensor[B, 77] int64) -> Tensor[B, 77, " + std::to_string(output_dim_) + "]"
           : "forward(waveform: Tensor[B, N] float32, lengths: Tensor[B] int64) -> Tensor[B, T', " +
                 std::to_string(output_dim_) + "]";
  auto method = module_.find_method("forward");
  if (!method)
    throw UserError(at + ": has no forward method; a " + domain_name(domain_) + " encoder needs " + contract);
  const auto& schema = method->function().getSchema();
  const auto& args = schema.arguments();
  const size_t want = text ? 1 : 2;
  std::string got;
  for (size_t i = 1; i < args.size(); ++i) got += (i > 1 ? ", " : "") + args[i].name() + ": " + args[i].type()->str();
  if (args.size() != want + 1) {
    throw UserError(at + ": forward takes " + std::to_string(args.size() - 1) + " input(s) (" + got + "), a " +
                    domain_name(domain_) + " encoder needs " + contract);
  }
  for (size_t i = 1; i < args.size(); ++i) {
    if (args[i].type()->kind() != c10::TypeKind::TensorType) {
      throw UserError(at + ": forward input " + args[i].name() + " is " + args[i].type()->str() +
                      ", expected Tensor; needs " + contract);
    }
  }
  if (schema.returns().size() != 1 || schema.returns()[0].type()->kind() != c10::TypeKind::TensorType) {
    throw UserError(at + ": forward must return one Tensor, it returns " + schema.returns()[0].type()->str() +
                    "; needs " + contract);
  }
  if (frozen_) {
    module_.eval();
    for (auto p : module_.parameters()) p.requires_grad_(false);
  } else {
    // Trainable: the module's parameters become this module's, so optimisers see them.
    for (const auto& p : module_.named_parameters(/*recurse=*/true)) {
      std::string name = p.name;
      std::replace(name.begin(), name.end(), '.', '_');
      register_parameter("ts_" + name, p.value);
    }
  }
  // Probe: a batch of two through forward, checked against the declared shape.
  torch::Tensor probe;
  {
    torch::NoGradGuard no_grad;
    if (text) {
      auto ids = torch::zeros({2, ClipTokenizer::kContextLength}, torch::kInt64);
      ids.select(1, 0).fill_(ClipTokenizer::kStartOfText);
      ids.select(1, 1).fill_(320);
      ids.select(1, 2).fill_(ClipTokenizer::kEndOfText);
      probe = run({ids}, "probe");
    } else {
      probe = run({torch::randn({2, 16000}) * 0.01, torch::tensor({16000, 8000}, torch::kInt64)}, "probe");
    }
  }
  const bool ok = probe.dim() == 3 && probe.size(0) == 2 && probe.size(2) == output_dim_ &&
                  (!text || probe.size(1) == ClipTokenizer::kContextLength) && probe.size(1) >= 1;
  if (!ok) {
    throw UserError(at + ": forward returned " + shape_of(probe) + " for a batch of 2, expected " +
                    (text ? "[2, 77, " : "[2, T', ") + std::to_string(output_dim_) + "] (" + where_ +
                    ".output_dim = " + std::to_string(output_dim_) + ")");
  }
  if (num_speakers > 0) speaker = register_module("speaker", torch::nn::Embedding(num_speakers, output_dim_));
}

torch::Tensor TorchScriptEncoderImpl::run(const std::vector<torch::jit::IValue>& inputs, const std::string& what) {
  torch::jit::IValue out;
  try {
    out = module_.forward(inputs);
  } catch (const c10::Error& e) {
    std::string msg = e.what_without_backtrace();
    msg = msg.substr(0, msg.find('\n'));
    throw UserError(where_ + ".path: " + path_ + ": forward failed on the " + what + " batch (" + msg + ")");
  }
  if (!out.isTensor())
    throw UserError(where_ + ".path: " + path_ + ": forward returned " + out.tagKind() + ", expected a Tensor");
  return out.toTensor();
}

EncodedCondition TorchScriptEncoderImpl::encode_ids(const torch::Tensor& ids) {
  std::optional<torch::NoGradGuard> no_grad;
  if (frozen_) no_grad.emplace();
  auto states = run({ids}, "input");
  if (states.dim() != 3 || states.size(0) != ids.size(0) || states.size(2) != output_dim_)
    throw UserError(where_ + ".path: " + path_ + ": forward returned " + shape_of(states) + " for ids " +
                    shape_of(ids));
  // Valid up to and including the end of text (CLIP's causal mask).
  const auto eot = (ids == ClipTokenizer::kEndOfText).to(torch::kInt64).argmax(1, /*keepdim=*/true);
  const auto t = torch::arange(states.size(1), ids.options()).unsqueeze(0);
  return {states.to(torch::kFloat32), (t <= eot).to(states.device())};
}

EncodedCondition TorchScriptEncoderImpl::encode_waveforms(const torch::Tensor& waveform, const torch::Tensor& lengths) {
  std::optional<torch::NoGradGuard> no_grad;
  if (frozen_) no_grad.emplace();
  auto states = run({waveform, lengths}, "input");
  if (states.dim() != 3 || states.size(0) != waveform.size(0) || states.size(2) != output_dim_)
    throw UserError(where_ + ".path: " + path_ + ": forward returned " + shape_of(states) + " for waveform " +
                    shape_of(waveform));
  const int64_t t = states.size(1);
  const auto valid =
      torch::ceil(lengths.to(torch::kFloat64) * (frame_rate_ / io::kAudioRate)).to(torch::kInt64).clamp(1, t);
  const auto mask = torch::arange(t, torch::kInt64).unsqueeze(0) < valid.unsqueeze(1);
  return {states.to(torch::kFloat32), mask.to(states.device())};
}

EncodedCondition TorchScriptEncoderImpl::forward(const std::vector<const Condition*>& batch, int64_t caption) {
  if (domain_ == Domain::text) {
    std::vector<std::string> texts;
    for (const Condition* c : batch) texts.push_back(pick_caption(*c, caption, caption_choice_, rng_));
    return encode_ids(clip_->tokenize_batch(texts).to(device_of(*this)));
  }
  EncodedCondition out;
  std::vector<std::string> entries(batch.size());
  std::vector<torch::Tensor> cached(batch.size());
  bool all_hit = !cache_dir_.empty() && frozen_;
  if (all_hit) {
    for (size_t i = 0; i < batch.size(); ++i) {
      const std::string& audio = batch[i]->audio_path;
      if (audio.empty() || !fs::exists(audio)) {
        all_hit = false;
        continue;
      }
      entries[i] = fs::join(cache_dir_, file_content_hash(audio) + "-" + module_hash_ + ".npy");
      if (fs::exists(entries[i])) {
        try {
          cached[i] = io::read_npy(entries[i]);
        } catch (const UserError&) {
          cached[i] = torch::Tensor();  // unreadable entry: recompute and rewrite it
        }
      }
      if (!cached[i].defined() || cached[i].dim() != 2 || cached[i].size(1) != output_dim_) all_hit = false;
    }
  }
  if (all_hit) {
    ++cache_hits_;
    int64_t longest = 1;
    for (const auto& c : cached) longest = std::max(longest, c.size(0));
    auto states = torch::zeros({static_cast<int64_t>(batch.size()), longest, output_dim_});
    auto mask = torch::zeros({static_cast<int64_t>(batch.size()), longest}, torch::kBool);
    for (size_t i = 0; i < batch.size(); ++i) {
      states[static_cast<int64_t>(i)].narrow(0, 0, cached[i].size(0)).copy_(cached[i]);
      mask[static_cast<int64_t>(i)].narrow(0, 0, cached[i].size(0)).fill_(true);
    }
    out = {states.to(device_of(*this)), mask.to(device_of(*this))};
  } else {
    const auto w = batch_waveforms(batch);
    out = encode_waveforms(w.waveform.to(device_of(*this)), w.lengths.to(device_of(*this)));
    if (!cache_dir_.empty() && frozen_) {
      ++cache_misses_;
      for (size_t i = 0; i < batch.size(); ++i) {
        if (entries[i].empty() || (cached[i].defined() && cached[i].dim() == 2 && cached[i].size(1) == output_dim_))
          continue;
        const int64_t valid = out.mask[static_cast<int64_t>(i)].sum().item<int64_t>();
        io::write_npy(entries[i], out.states[static_cast<int64_t>(i)].narrow(0, 0, valid).detach().cpu().contiguous());
      }
    }
  }
  if (speaker) out = append_speaker(out, speaker, batch, speaker->options.num_embeddings());
  return out;
}

void TorchScriptEncoderImpl::set_output_cache(const std::string& dir) {
  if (dir.empty()) return;
  if (domain_ == Domain::text) throw std::logic_error("set_output_cache: audio encoders only");
  fs::make_directories(dir);
  cache_dir_ = dir;
  // The encoder's identity: its file's bytes and the contract parameters the states depend on.
  module_hash_ =
      content_hash(fs::read_file(path_) + "|" + std::to_string(output_dim_) + "|" + fmt::format("{}", frame_rate_))
          .substr(0, 16);
}

void TorchScriptEncoderImpl::set_caption_choice(const std::string& choice, int64_t seed) {
  caption_choice_ = choice;
  rng_.seed(static_cast<uint64_t>(seed));
}

void TorchScriptEncoderImpl::train(bool on) {
  ConditionEncoderImpl::train(on);
  module_.train(on && !frozen_);
}

// ----- construction

ConditionEncoder make_text_encoder(const TextEncoderOptions& o, const std::string& where,
                                   const std::vector<std::string>& training_captions) {
  if (o.kind == "clip_torchscript") {
    if (o.path.empty()) throw UserError(where + ".path: required when kind is clip_torchscript");
    auto clip = std::make_shared<const ClipTokenizer>(o.vocab.empty() ? default_clip_vocab() : o.vocab);
    auto enc = std::make_shared<TorchScriptEncoderImpl>(Domain::text, o.path, o.output_dim, 0.0, o.frozen, where, clip);
    enc->set_caption_choice(o.caption, o.seed);
    return enc;
  }
  WordTokenizer words;
  if (!o.vocab.empty() && fs::exists(o.vocab)) {
    words = WordTokenizer::load(o.vocab);
  } else if (!training_captions.empty()) {
    words = WordTokenizer::build(training_captions, o.words);
    if (!o.vocab.empty()) words.save(o.vocab);
  } else {
    throw UserError(where +
                    ".vocab: " + (o.vocab.empty() ? std::string("not set") : quote(o.vocab) + " does not exist") +
                    " and no training captions were given to build the word vocabulary from");
  }
  return std::make_shared<BuiltinTextEncoderImpl>(o, std::move(words));
}

ConditionEncoder make_audio_encoder(Domain domain, const AudioEncoderOptions& o, const std::string& where) {
  if (domain == Domain::text) throw std::logic_error("make_audio_encoder: text is not an audio domain");
  if (o.kind == "torchscript") {
    if (o.path.empty()) throw UserError(where + ".path: required when kind is torchscript");
    auto enc = std::make_shared<TorchScriptEncoderImpl>(domain, o.path, o.output_dim, o.frame_rate, o.frozen, where,
                                                        nullptr, domain == Domain::speech ? o.num_speakers : 0);
    if (o.frozen) enc->set_output_cache(o.cache);
    return enc;
  }
  return std::make_shared<BuiltinAudioEncoderImpl>(domain, o);
}

AdaptedEncoderImpl::AdaptedEncoderImpl(ConditionEncoder e, const AdapterOptions& a) : encoder(std::move(e)) {
  register_module("encoder", encoder);
  adapter = register_module("adapter", Adapter(encoder->output_dim(), a));
}

EncodedCondition AdaptedEncoderImpl::forward(const std::vector<const Condition*>& batch, int64_t caption) {
  auto e = encoder->forward(batch, caption);
  return {adapter(e.states) * e.mask.unsqueeze(-1).to(e.states.scalar_type()), e.mask};
}

}  // namespace ude2::encoders
