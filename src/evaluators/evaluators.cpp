#include "evaluators/evaluators.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <map>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/config.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "evaluators/evaluator_models.h"
#include "evaluators/motion_features.h"
#include "io/audio.h"

namespace ude2::evaluators {

// ---------------------------------------------------------------------------------------------- motion VAE

constexpr int64_t kOfficialPositions = 1000;  // the official PositionalEncoding's max_len

MotionEncoderImpl::MotionEncoderImpl(int64_t feature_dim, const MotionAeOptions& o) {
  input = register_module("input", torch::nn::Linear(feature_dim, o.d_model));
  tokens = register_parameter("tokens", torch::randn({2, o.d_model}) * 0.02);
  if (o.architecture == "official") {
    sinusoid = register_buffer("sinusoid", torch::zeros({kOfficialPositions, o.d_model}));
    layers = register_module("layers", torch::nn::ModuleList());
    for (int64_t i = 0; i < o.layers; ++i)
      layers->push_back(torch::nn::TransformerEncoderLayer(torch::nn::TransformerEncoderLayerOptions(o.d_model, o.heads)
                                                               .dim_feedforward(o.ff_dim)
                                                               .dropout(o.dropout)
                                                               .activation(torch::kGELU)));
    return;
  }
  encoders::TransformerOptions t;
  t.d_model = o.d_model;
  t.layers = o.layers;
  t.heads = o.heads;
  t.ff_dim = o.ff_dim;
  t.dropout = o.dropout;
  t.max_length = o.max_frames + 2;
  encoder = register_module("encoder", encoders::SequenceEncoder(t));
  to_mu = register_module("to_mu", torch::nn::Linear(o.d_model, o.d_model));
  to_logvar = register_module("to_logvar", torch::nn::Linear(o.d_model, o.d_model));
}

MotionEncoderImpl::Output MotionEncoderImpl::forward(const torch::Tensor& x, const torch::Tensor& mask) {
  const int64_t b = x.size(0);
  auto h = torch::cat({tokens.unsqueeze(0).expand({b, 2, tokens.size(1)}), input(x)}, 1);
  auto m = torch::cat({torch::ones({b, 2}, mask.options()), mask}, 1);
  if (layers) {
    if (h.size(1) > sinusoid.size(0))
      throw UserError("motion prior: " + std::to_string(h.size(1) - 2) + " frames exceed the official encoder's " +
                      std::to_string(sinusoid.size(0) - 2));
    h = (h + sinusoid.narrow(0, 0, h.size(1)).unsqueeze(0)).transpose(0, 1);  // [T + 2, B, d]
    const auto padding = m.logical_not();
    for (const auto& layer : *layers) h = layer->as<torch::nn::TransformerEncoderLayer>()->forward(h, {}, padding);
    return {h.select(0, 0), h.select(0, 1)};
  }
  auto out = encoder(h, m);
  return {to_mu(out.select(1, 0)), to_logvar(out.select(1, 1))};
}

MotionDecoderImpl::MotionDecoderImpl(int64_t feature_dim, const MotionAeOptions& o) : d_(o.d_model) {
  // Sinusoidal encodings of the frame index (Vaswani et al.): the decoder's queries.
  auto pos = torch::arange(o.max_frames, torch::kFloat).unsqueeze(1);
  auto div = torch::exp(torch::arange(0, o.d_model, 2, torch::kFloat) * (-std::log(10000.0) / o.d_model));
  auto pe = torch::zeros({o.max_frames, o.d_model});
  pe.slice(1, 0, o.d_model, 2) = torch::sin(pos * div);
  pe.slice(1, 1, o.d_model, 2) = torch::cos(pos * div).slice(1, 0, o.d_model / 2);
  queries = register_buffer("queries", pe);
  latent = register_module("latent", torch::nn::Linear(o.d_model, o.d_model));
  decoder = register_module(
      "decoder",
      torch::nn::TransformerDecoder(torch::nn::TransformerDecoderOptions(
          torch::nn::TransformerDecoderLayerOptions(o.d_model, o.heads).dim_feedforward(o.ff_dim).dropout(o.dropout),
          o.layers)));
  output = register_module("output", torch::nn::Linear(o.d_model, feature_dim));
}

torch::Tensor MotionDecoderImpl::forward(const torch::Tensor& z, const torch::Tensor& mask) {
  const int64_t b = z.size(0), t = mask.size(1);
  if (t > queries.size(0))
    throw UserError("motion decoder: " + std::to_string(t) + " frames is more than max_frames " +
                    std::to_string(queries.size(0)));
  auto tgt = queries.narrow(0, 0, t).unsqueeze(1).expand({t, b, d_});
  auto memory = latent(z).unsqueeze(0);  // [1, B, d]
  auto h = decoder->forward(tgt, memory, torch::Tensor(), torch::Tensor(), mask.logical_not());
  return output(h.transpose(0, 1)) * mask.unsqueeze(-1).to(h.scalar_type());
}

MotionVaeImpl::MotionVaeImpl(int64_t feature_dim, const MotionAeOptions& o) : feature_dim_(feature_dim), options_(o) {
  encoder = register_module("encoder", MotionEncoder(feature_dim, o));
  if (o.architecture != "official") decoder = register_module("decoder", MotionDecoder(feature_dim, o));
  feature_mean = register_buffer("feature_mean", torch::zeros({feature_dim}));
  feature_std = register_buffer("feature_std", torch::ones({feature_dim}));
}

torch::Tensor MotionVaeImpl::normalize(const torch::Tensor& raw) const {
  if (raw.size(-1) != feature_dim_)
    throw UserError("motion features have " + std::to_string(raw.size(-1)) +
                    " values per frame; the evaluator was "
                    "trained on " +
                    std::to_string(feature_dim_) + " (another skeleton, or hands on/off)");
  return (raw.to(feature_mean.device()) - feature_mean) / feature_std;
}

void MotionVaeImpl::set_statistics(const torch::Tensor& mean, const torch::Tensor& stddev) {
  torch::NoGradGuard no_grad;
  feature_mean.copy_(mean);
  feature_std.copy_(stddev.clamp_min(1e-3));
}

MotionVaeImpl::Output MotionVaeImpl::forward(const torch::Tensor& x, const torch::Tensor& mask) {
  if (!decoder)
    throw UserError("the official motion prior is an encoder only: it embeds motion, it is not trained here");
  auto e = encoder(x, mask);
  auto z = e.mu;
  if (is_training()) z = e.mu + torch::randn_like(e.mu) * torch::exp(0.5 * e.logvar);
  return {e.mu, e.logvar, z, decoder(z, mask)};
}

// ---------------------------------------------------------------------------------------------- align net

AlignNetImpl::AlignNetImpl(MotionVae motion_vae, encoders::ConditionEncoder cond, int64_t d, int64_t adapter_hidden,
                           bool layer_norm, int64_t classes, bool decode_back)
    : motion(std::move(motion_vae)), condition(std::move(cond)) {
  register_module("motion", motion);
  register_module("condition", condition);
  encoders::AdapterOptions a;
  a.d = d;
  a.hidden = adapter_hidden;
  a.layer_norm = layer_norm;
  motion_adapter = register_module("motion_adapter", encoders::Adapter(motion->options().d_model, a));
  condition_adapter = register_module("condition_adapter", encoders::Adapter(condition->output_dim(), a));
  if (decode_back) to_latent = register_module("to_latent", torch::nn::Linear(d, motion->options().d_model));
  if (classes > 0) centres = register_parameter("centres", torch::randn({classes, d}) / std::sqrt(double(d)));
}

torch::Tensor AlignNetImpl::embed_motion(const torch::Tensor& x, const torch::Tensor& mask) {
  return motion_adapter(motion->encoder(x, mask).mu);
}

torch::Tensor AlignNetImpl::pooled_condition(const std::vector<const Condition*>& batch, int64_t caption) {
  auto e = condition->forward(batch, caption);
  auto m = e.mask.unsqueeze(-1).to(e.states.scalar_type());
  return (e.states * m).sum(1) / m.sum(1).clamp_min(1.0);
}

torch::Tensor AlignNetImpl::reconstruct(const torch::Tensor& aligned, const torch::Tensor& mask) {
  return motion->decoder(to_latent(aligned), mask);
}

void AlignNetImpl::train(bool on) {
  torch::nn::Module::train(on);
  if (frozen_encoder_) motion->encoder->train(false);
  if (frozen_decoder_) motion->decoder->train(false);
  condition->train(on);  // a frozen condition encoder keeps itself in eval mode
}

// ---------------------------------------------------------------------------------------------- losses

torch::Tensor info_nce(const torch::Tensor& a, const torch::Tensor& b, double tau, const torch::Tensor& exclude) {
  const auto an = torch::nn::functional::normalize(a, torch::nn::functional::NormalizeFuncOptions().dim(1));
  const auto bn = torch::nn::functional::normalize(b, torch::nn::functional::NormalizeFuncOptions().dim(1));
  auto logits = torch::matmul(an, bn.t()) / tau;
  const int64_t n = a.size(0);
  const auto target = torch::arange(n, torch::TensorOptions().dtype(torch::kLong).device(a.device()));
  if (exclude.defined()) {
    auto ex =
        exclude.to(a.device())
            .to(torch::kBool)
            .logical_and(torch::eye(n, torch::TensorOptions().dtype(torch::kBool).device(a.device())).logical_not());
    logits = logits.masked_fill(ex, -1e9);
  }
  return 0.5 * (torch::nn::functional::cross_entropy(logits, target) +
                torch::nn::functional::cross_entropy(logits.t(), target));
}

namespace {
std::vector<std::string> words_of(const std::string& s) {
  std::vector<std::string> out;
  std::string w;
  for (char ch : s) {
    const auto c = static_cast<unsigned char>(ch);
    if (std::isalnum(c)) {
      w += static_cast<char>(std::tolower(c));
    } else if (!w.empty()) {
      out.push_back(w);
      w.clear();
    }
  }
  if (!w.empty()) out.push_back(w);
  return out;
}
}  // namespace

torch::Tensor word_similarity(const std::vector<std::string>& captions) {
  std::map<std::string, int64_t> vocab;
  std::vector<std::map<int64_t, double>> counts(captions.size());
  for (size_t i = 0; i < captions.size(); ++i)
    for (const auto& w : words_of(captions[i])) {
      auto it = vocab.emplace(w, static_cast<int64_t>(vocab.size())).first;
      counts[i][it->second] += 1.0;
    }
  const auto n = static_cast<int64_t>(captions.size());
  auto m = torch::zeros({n, std::max<int64_t>(1, static_cast<int64_t>(vocab.size()))}, torch::kDouble);
  auto acc = m.accessor<double, 2>();
  for (int64_t i = 0; i < n; ++i)
    for (const auto& [k, c] : counts[static_cast<size_t>(i)]) acc[i][k] = c;
  m = torch::nn::functional::normalize(m, torch::nn::functional::NormalizeFuncOptions().dim(1));
  return torch::matmul(m, m.t());
}

ClusterLosses cluster_losses(const torch::Tensor& z, const torch::Tensor& centres, const torch::Tensor& labels,
                             double margin) {
  const int64_t c = centres.size(0);
  // Distances [B, C] from squared norms, with a floor so the gradient of the square root stays finite.
  auto sq = (z.unsqueeze(1) - centres.unsqueeze(0)).pow(2).sum(-1);
  auto dist = torch::sqrt(sq.clamp_min(1e-12));
  const auto y = labels.to(z.device()).to(torch::kLong);
  auto own = torch::nn::functional::one_hot(y, c).to(torch::kBool);
  auto pull = sq.masked_select(own);                                    // [B]
  auto push = torch::relu(margin - dist).pow(2).masked_fill(own, 0.0);  // [B, C]
  auto clustering = (pull + push.sum(1) / std::max<int64_t>(1, c - 1)).mean();
  auto logits = -dist;
  return {clustering, torch::nn::functional::cross_entropy(logits, y), logits};
}

torch::Tensor masked_mse(const torch::Tensor& a, const torch::Tensor& b, const torch::Tensor& mask) {
  auto m = mask.unsqueeze(-1).to(a.scalar_type());
  return ((a - b).pow(2) * m).sum() / (m.sum() * a.size(-1)).clamp_min(1.0);
}

torch::Tensor kl_divergence(const torch::Tensor& mu, const torch::Tensor& logvar) {
  return (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(1)).mean();
}

// ---------------------------------------------------------------------------------------------- Evaluator

struct Evaluator::Impl {
  std::string kind, dir;
  std::string fallback;  // why `dir` is the latest checkpoint and not the best one ("" when it is what was named)
  int64_t feature_dim = 0;
  double fps = 30.0;
  MotionAeOptions ae;
  MotionVae vae{nullptr};
  AlignNet net{nullptr};
  std::vector<std::string> classes;
  torch::Device device = torch::kCPU;
  int64_t batch = 64;

  torch::nn::Module& module() { return net ? static_cast<torch::nn::Module&>(*net) : *vae; }

  // Windows of one sequence of L frames: n = ceil(L / max) consecutive windows of ceil(L / n) frames.
  std::vector<std::pair<int64_t, int64_t>> windows(int64_t length) const {
    const int64_t max = ae.max_frames;
    const int64_t n = std::max<int64_t>(1, (length + max - 1) / max);
    const int64_t step = (length + n - 1) / n;
    std::vector<std::pair<int64_t, int64_t>> out;
    for (int64_t b = 0; b < length; b += step) out.emplace_back(b, std::min(step, length - b));
    if (out.empty()) out.emplace_back(0, 1);
    return out;
  }

  torch::Tensor finish(torch::Tensor e) const {
    if (kind == "text_motion")
      e = torch::nn::functional::normalize(e, torch::nn::functional::NormalizeFuncOptions().dim(1));
    return e;
  }

  // Embeddings of raw feature sequences [L_i, F] (the windows' mean per sequence).
  torch::Tensor embed_sequences(const std::vector<torch::Tensor>& seqs) {
    torch::NoGradGuard no_grad;
    module().eval();
    struct Piece {
      size_t seq;
      int64_t begin, length;
    };
    std::vector<Piece> pieces;
    for (size_t i = 0; i < seqs.size(); ++i) {
      if (seqs[i].size(-1) != feature_dim)
        throw UserError("motion features have " + std::to_string(seqs[i].size(-1)) +
                        " values per frame; the evaluator " + dir + " was trained on " + std::to_string(feature_dim) +
                        " (another skeleton, or hands on/off)");
      for (const auto& [b, l] : windows(std::max<int64_t>(1, seqs[i].size(0)))) pieces.push_back({i, b, l});
    }
    const int64_t d = net ? net->motion_adapter->out_dim() : ae.d_model;
    auto sums = torch::zeros({static_cast<int64_t>(seqs.size()), d});
    auto counts = torch::zeros({static_cast<int64_t>(seqs.size()), 1});
    for (size_t p0 = 0; p0 < pieces.size(); p0 += static_cast<size_t>(batch)) {
      const size_t p1 = std::min(pieces.size(), p0 + static_cast<size_t>(batch));
      int64_t longest = 1;
      for (size_t p = p0; p < p1; ++p) longest = std::max(longest, pieces[p].length);
      const auto rows = static_cast<int64_t>(p1 - p0);
      auto x = torch::zeros({rows, longest, feature_dim});
      auto mask = torch::zeros({rows, longest}, torch::kBool);
      for (size_t p = p0; p < p1; ++p) {
        const auto& pc = pieces[p];
        const auto r = static_cast<int64_t>(p - p0);
        const auto& s = seqs[pc.seq];
        if (s.size(0) == 0) continue;
        x[r].narrow(0, 0, pc.length).copy_(s.narrow(0, pc.begin, pc.length));
        mask[r].narrow(0, 0, pc.length).fill_(true);
      }
      mask.select(1, 0).fill_(true);  // an empty sequence still gets one (zero) frame
      auto xn = vae->normalize(x.to(device)) * mask.to(device).unsqueeze(-1).to(torch::kFloat);
      auto m = mask.to(device);
      auto e = net ? net->embed_motion(xn, m) : vae->encoder(xn, m).mu;
      e = finish(e).to(torch::kCPU);
      for (size_t p = p0; p < p1; ++p) {
        const auto i = static_cast<int64_t>(pieces[p].seq);
        sums[i] += e[static_cast<int64_t>(p - p0)];
        counts[i] += 1;
      }
    }
    return finish(sums / counts).to(device);
  }
};

Evaluator::Evaluator(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Evaluator::~Evaluator() = default;

std::string Evaluator::kind() const { return impl_->kind; }
int64_t Evaluator::dim() const { return impl_->net ? impl_->net->motion_adapter->out_dim() : impl_->ae.d_model; }
int64_t Evaluator::max_frames() const { return impl_->ae.max_frames; }
double Evaluator::fps() const { return impl_->fps; }
bool Evaluator::hands() const { return impl_->ae.hands; }
std::string Evaluator::checkpoint() const { return impl_->dir; }
std::string Evaluator::source() const {
  return impl_->fallback.empty() ? impl_->dir : impl_->dir + " (FALLBACK to latest: " + impl_->fallback + ")";
}
std::vector<std::string> Evaluator::classes() const { return impl_->classes; }

void Evaluator::to(torch::Device device) {
  impl_->device = device;
  impl_->module().to(device);
}

torch::Tensor Evaluator::features(const MotionClip& clip) const {
  return impl_->ae.architecture == "official" ? official_body_features(clip) : motion_features(clip, impl_->ae.hands);
}

torch::Tensor Evaluator::embed_motion(const std::vector<MotionClip>& clips) {
  std::vector<torch::Tensor> seqs;
  seqs.reserve(clips.size());
  for (const auto& c : clips) seqs.push_back(features(c));
  return impl_->embed_sequences(seqs);
}

torch::Tensor Evaluator::embed_features(const torch::Tensor& feats, const torch::Tensor& mask) {
  if (feats.dim() != 3 || mask.dim() != 2 || mask.size(0) != feats.size(0) || mask.size(1) != feats.size(1))
    throw UserError("embed_features: expected feats [B, T, F] and mask [B, T]");
  std::vector<torch::Tensor> seqs;
  const auto f = feats.to(torch::kCPU).to(torch::kFloat);
  const auto m = mask.to(torch::kCPU).to(torch::kBool);
  for (int64_t b = 0; b < f.size(0); ++b) seqs.push_back(f[b].index({m[b]}));
  return impl_->embed_sequences(seqs);
}

torch::Tensor Evaluator::embed_condition(const std::vector<const Condition*>& conditions, int64_t caption) {
  auto& im = *impl_;
  if (!im.net)
    throw UserError(im.dir + ": embed_condition: a motion_ae evaluator has no condition encoder (use a text_motion, "
                             "mdsc or speaker_id checkpoint)");
  torch::NoGradGuard no_grad;
  im.net->eval();
  const int64_t d = dim();
  auto out = torch::zeros({static_cast<int64_t>(conditions.size()), d});
  if (im.kind == "text_motion") {
    for (size_t i0 = 0; i0 < conditions.size(); i0 += static_cast<size_t>(im.batch)) {
      const size_t i1 = std::min(conditions.size(), i0 + static_cast<size_t>(im.batch));
      std::vector<const Condition*> chunk(conditions.begin() + static_cast<long>(i0),
                                          conditions.begin() + static_cast<long>(i1));
      auto e = im.finish(im.net->embed_condition(chunk, std::max<int64_t>(0, caption))).to(torch::kCPU);
      out.narrow(0, static_cast<int64_t>(i0), e.size(0)).copy_(e);
    }
    return out.to(im.device);
  }
  // Audio: windows of max_frames / fps seconds, the mean of their embeddings.
  const int64_t window = static_cast<int64_t>(std::llround(im.ae.max_frames / im.fps * io::kAudioRate));
  struct Piece {
    size_t cond;
    Condition c;
  };
  std::vector<Piece> pieces;
  for (size_t i = 0; i < conditions.size(); ++i) {
    const Condition& src = *conditions[i];
    torch::Tensor wave = src.waveform;
    if (!wave.defined() || wave.numel() == 0) {
      if (src.audio_path.empty()) throw UserError("embed_condition: condition " + std::to_string(i) + " has no audio");
      wave = io::decode_audio(src.audio_path, io::kAudioRate).samples;
    }
    const int64_t n = wave.size(0);
    const int64_t parts = std::max<int64_t>(1, (n + window - 1) / window);
    const int64_t step = std::max<int64_t>(1, (n + parts - 1) / parts);
    for (int64_t b = 0; b < std::max<int64_t>(n, 1); b += step) {
      Condition c;
      c.domain = src.domain;
      c.speaker = src.speaker;
      c.genre = src.genre;
      c.waveform = n > 0 ? wave.narrow(0, b, std::min(step, n - b)) : torch::zeros({1600});
      pieces.push_back({i, std::move(c)});
    }
  }
  auto counts = torch::zeros({static_cast<int64_t>(conditions.size()), 1});
  for (size_t p0 = 0; p0 < pieces.size(); p0 += static_cast<size_t>(im.batch)) {
    const size_t p1 = std::min(pieces.size(), p0 + static_cast<size_t>(im.batch));
    std::vector<const Condition*> chunk;
    for (size_t p = p0; p < p1; ++p) chunk.push_back(&pieces[p].c);
    auto e = im.net->embed_condition(chunk).to(torch::kCPU);
    for (size_t p = p0; p < p1; ++p) {
      const auto i = static_cast<int64_t>(pieces[p].cond);
      out[i] += e[static_cast<int64_t>(p - p0)];
      counts[i] += 1;
    }
  }
  return (out / counts.clamp_min(1)).to(im.device);
}

torch::Tensor Evaluator::centres() const {
  if (!impl_->net || !impl_->net->centres.defined())
    throw UserError(impl_->dir + ": centres: a " + impl_->kind +
                    " evaluator has no cluster centres (mdsc and "
                    "speaker_id have)");
  return impl_->net->centres.detach().clone();
}

int64_t Evaluator::class_of(const Condition& c) const {
  std::string name;
  if (impl_->kind == "mdsc") name = c.genre;
  else if (impl_->kind == "speaker_id") name = c.speaker >= 0 ? std::to_string(c.speaker) : "";
  else return -1;
  const auto& cl = impl_->classes;
  const auto it = std::find(cl.begin(), cl.end(), name);
  return it == cl.end() ? -1 : static_cast<int64_t>(it - cl.begin());
}

MotionPrior MotionPrior::load(const std::string& path) {
  return MotionPrior(std::shared_ptr<Evaluator>(Evaluator::load(path)));
}

}  // namespace ude2::evaluators

// ---------------------------------------------------------------------------------------------- loading

namespace ude2::evaluators {

void write_evaluator_meta(const std::string& dir, const EvaluatorMeta& meta) {
  Json j;
  j["format"] = kEvaluatorFormat;
  j["kind"] = meta.kind;
  j["feature_dim"] = meta.feature_dim;
  j["fps"] = meta.fps;
  j["motion_ae"] = config::to_json(meta.ae);
  j["model"] = meta.model;
  j["classes"] = meta.classes;
  fs::write_file_atomic(fs::join(dir, "evaluator.json"), j.dump(2) + "\n");
}

EvaluatorMeta read_evaluator_meta(const std::string& dir) {
  const std::string path = fs::join(dir, "evaluator.json");
  if (!fs::exists(path))
    throw UserError(dir + ": not an evaluator checkpoint (no evaluator.json; expected a checkpoint or run directory of "
                          "model kind motion_ae, text_motion, mdsc or speaker_id)");
  const Json j = config::parse_json(fs::read_file(path), path);
  EvaluatorMeta m;
  try {
    const int format = static_cast<int>(config::json_int(j.at("format"), path + ": format", 0, 1 << 30));
    if (format > kEvaluatorFormat)
      throw UserError(path + ": format " + std::to_string(format) + " was written by a later version (this one reads " +
                      std::to_string(kEvaluatorFormat) + ")");
    m.kind = j.at("kind").get<std::string>();
    m.feature_dim = config::json_int(j.at("feature_dim"), path + ": feature_dim", 1, 1 << 20);
    m.fps = j.at("fps").get<double>();
    m.model = j.at("model");
    m.classes = j.at("classes").get<std::vector<std::string>>();
    config::Sources src;
    src.root = path;
    config::Reader r(&j.at("motion_ae"), "motion_ae", &src);
    describe(r, m.ae);
    r.finish();
  } catch (const Json::exception& e) {
    throw UserError(path + ": " + e.what());
  }
  return m;
}

namespace {
template <class T>
T parse_section(const Json& model, const std::string& where) {
  config::Sources src;
  src.root = where;
  config::Reader r(&model, "model", &src);
  T o;
  describe(r, o);
  r.finish();
  return o;
}
}  // namespace

TextMotionOptions text_motion_options(const Json& model, const std::string& where) {
  return parse_section<TextMotionOptions>(model, where);
}

ClusterModelOptions cluster_options(const Json& model, const std::string& where) {
  ClusterModelOptions o;
  // The audio section's defaults depend on the kind.
  const std::string kind = model.is_object() && model.contains("kind") && model["kind"].is_string()
                               ? model["kind"].get<std::string>()
                               : "mdsc";
  o.audio = kind == "speaker_id" ? encoders::default_speech_options() : encoders::default_music_options();
  config::Sources src;
  src.root = where;
  config::Reader r(&model, "model", &src);
  describe(r, o);
  r.finish();
  return o;
}

AlignNet make_align_net(const std::string& kind, MotionVae motion, encoders::ConditionEncoder condition,
                        const Json& model, int64_t classes) {
  if (kind == "text_motion") {
    const auto o = text_motion_options(model, "model");
    return AlignNet(std::move(motion), std::move(condition), o.d, o.adapter_hidden, true, 0, true);
  }
  const auto o = cluster_options(model, "model");
  return AlignNet(std::move(motion), std::move(condition), o.d, o.adapter_hidden, false, classes, false);
}

std::unique_ptr<Evaluator> make_evaluator(const EvaluatorMeta& meta, MotionVae vae, AlignNet net,
                                          const std::string& where) {
  auto im = std::make_unique<Evaluator::Impl>();
  im->kind = meta.kind;
  im->dir = where;
  im->feature_dim = meta.feature_dim;
  im->fps = meta.fps;
  im->ae = meta.ae;
  im->classes = meta.classes;
  im->vae = std::move(vae);
  im->net = std::move(net);
  return std::make_unique<Evaluator>(std::move(im));
}

std::unique_ptr<Evaluator> Evaluator::load(const std::string& path, bool fallback) {
  if (!fs::exists(path)) throw UserError(path + ": no such evaluator checkpoint or run directory");
  std::string dir = path, fell_back;
  if (!fs::exists(fs::join(path, "state.json"))) {
    try {
      dir = resolve_checkpoint(path, "best");
    } catch (const UserError& e) {
      // A table scores with the model it names: a best checkpoint that fails its check stops it, unless the
      // fallback was asked for (eval.evaluators.fallback = latest), which is then warned and printed.
      if (!fallback)
        throw UserError(std::string(e.what()) +
                        " (the evaluator's best checkpoint; set eval.evaluators.fallback=latest "
                        "to score with its latest checkpoint instead)");
      dir = resolve_checkpoint(path, "latest");
      fell_back = std::string("best checkpoint failed: ") + e.what();
      log::warn("eval", "evaluator {}: using the latest checkpoint {} (eval.evaluators.fallback = latest): {}", path,
                dir, fell_back);
    }
  } else {
    verify_checkpoint(dir);
  }
  const auto meta = read_evaluator_meta(dir);
  auto im = std::make_unique<Impl>();
  im->kind = meta.kind;
  im->dir = dir;
  im->fallback = fell_back;
  im->feature_dim = meta.feature_dim;
  im->fps = meta.fps;
  im->ae = meta.ae;
  im->classes = meta.classes;
  im->vae = MotionVae(meta.feature_dim, meta.ae);
  if (meta.kind == "text_motion") {
    auto o = text_motion_options(meta.model, fs::join(dir, "evaluator.json"));
    if (o.text.kind == "builtin") o.text.vocab = fs::join(dir, "words.txt");
    auto text = encoders::make_text_encoder(o.text, "model.text");
    im->net = make_align_net(meta.kind, im->vae, text, meta.model, 0);
  } else if (meta.kind == "mdsc" || meta.kind == "speaker_id") {
    const auto o = cluster_options(meta.model, fs::join(dir, "evaluator.json"));
    auto audio =
        encoders::make_audio_encoder(meta.kind == "mdsc" ? Domain::music : Domain::speech, o.audio, "model.audio");
    im->net = make_align_net(meta.kind, im->vae, audio, meta.model, static_cast<int64_t>(meta.classes.size()));
  } else if (meta.kind != "motion_ae") {
    throw UserError(fs::join(dir, "evaluator.json") + ": kind " + quote(meta.kind) +
                    " is not an evaluator kind (motion_ae, text_motion, mdsc, speaker_id)");
  }
  load_module(im->module(), fs::join(dir, "model.pt"));
  im->module().eval();
  return std::make_unique<Evaluator>(std::move(im));
}

}  // namespace ude2::evaluators
