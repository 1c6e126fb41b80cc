#include "generator/unified.h"

#include <algorithm>
#include <set>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"

namespace ude2::generator {

std::vector<std::string> head_domains(const GeneratorOptions& o) {
  std::vector<std::string> out;
  for (const auto& h : o.heads)
    if (std::find(out.begin(), out.end(), h.domain) == out.end()) out.push_back(h.domain);
  return out;
}

std::string motion_prior_of(const UnifiedOptions& o, const std::string& domain) {
  if (o.motion_priors.is_object() && o.motion_priors.contains(domain) && o.motion_priors[domain].is_string())
    return o.motion_priors[domain].get<std::string>();
  return o.motion_prior;
}

namespace {
std::string joined(const std::vector<std::string>& names) {
  std::string out;
  for (const auto& n : names) out += (out.empty() ? "" : ", ") + n;
  return out;
}
}  // namespace

UnifiedModelImpl::UnifiedModelImpl(const UnifiedOptions& options, const std::vector<std::string>& training_captions)
    : options_(options), domains_(head_domains(options.generator)) {
  const int64_t d = options_.generator.transformer.d_model;
  const bool official = options_.generator.encoder.architecture == "official";
  if (official != (options_.encoders.adapter.kind == "none"))
    throw UserError("model.encoders.adapter.kind: " + quote(options_.encoders.adapter.kind) +
                    (official ? "; the official condition encoder projects the encoders' states itself (expected none)"
                              : "; none is for generator.encoder.architecture official (expected linear)"));
  if (!official && options_.encoders.adapter.d != d)
    throw UserError("model.encoders.adapter.d: " + std::to_string(options_.encoders.adapter.d) +
                    " must equal model.generator.transformer.d_model " + std::to_string(d) +
                    " (the adapters feed the condition encoder)");
  encoders::check(options_.encoders, "model.encoders");
  for (const auto& domain : domains_) {
    const std::string where = "model.encoders." + domain;
    const Domain kind = parse_domain(domain, "model.generator.heads (domain " + quote(domain) + ")");
    encoders::ConditionEncoder enc =
        kind == Domain::text
            ? encoders::make_text_encoder(options_.encoders.text, where, training_captions)
            : encoders::make_audio_encoder(kind,
                                           kind == Domain::music ? options_.encoders.music : options_.encoders.speech,
                                           where);
    auto adapted = encoders::AdaptedEncoder(enc, options_.encoders.adapter);
    encoders_.emplace(domain, register_module("encoder_" + domain, adapted));
  }
  generator = register_module("generator", Generator(options_.generator));
}

encoders::AdaptedEncoder UnifiedModelImpl::encoder(const std::string& domain) const {
  const auto it = encoders_.find(domain);
  if (it == encoders_.end())
    throw UserError("generator: no encoder for domain " + quote(domain) + " (it has " + joined(domains_) + ")");
  return it->second;
}

ConditionInput UnifiedModelImpl::encode(const std::vector<const Condition*>& batch, const std::string& domain,
                                        int64_t caption) {
  auto enc = encoder(domain);
  if (batch.empty()) throw UserError("generator.encode: empty batch of " + domain + " conditions");
  for (size_t i = 0; i < batch.size(); ++i)
    if (domain_name(batch[i]->domain) != domain)
      throw UserError("generator.encode: condition " + std::to_string(i) + " is a " + domain_name(batch[i]->domain) +
                      " condition, the batch is " + domain);
  const auto e = enc->forward(batch, caption);
  ConditionInput in;
  in.states = e.states;
  in.mask = e.mask;
  in.domain = domain;
  in.frame_rate = enc->encoder->frame_rate();
  const int64_t speakers = options_.generator.encoder.num_speakers;
  if (speakers > 0 && domain == "speech") {
    auto ids = torch::empty({static_cast<int64_t>(batch.size())}, torch::kLong);
    for (size_t i = 0; i < batch.size(); ++i) {
      const int64_t s = batch[i]->speaker;
      if (s < 0 || s >= speakers)
        throw UserError("generator.encode: speaker id " + std::to_string(s) + " of condition " + std::to_string(i) +
                        " is outside [0, " + std::to_string(speakers) + ") (model.generator.encoder.num_speakers)");
      ids[static_cast<int64_t>(i)] = s;
    }
    in.speaker = ids.to(e.states.device());
  }
  // The official encoder's emotion token: when every condition of the batch has an emotion.
  const bool emotions = std::all_of(batch.begin(), batch.end(), [](const Condition* c) { return c->emotion >= 0; });
  if (domain == "speech" && options_.generator.encoder.architecture == "official" && emotions) {
    const int64_t n = options_.generator.encoder.official.num_emotions;
    auto ids = torch::empty({static_cast<int64_t>(batch.size())}, torch::kLong);
    for (size_t i = 0; i < batch.size(); ++i) {
      if (batch[i]->emotion >= n)
        throw UserError("generator.encode: emotion id " + std::to_string(batch[i]->emotion) + " of condition " +
                        std::to_string(i) + " is outside [0, " + std::to_string(n) +
                        ") (model.generator.encoder.official.num_emotions)");
      ids[static_cast<int64_t>(i)] = batch[i]->emotion;
    }
    in.emotion = ids.to(e.states.device());
  }
  return in;
}

void UnifiedModelImpl::save_assets(const std::string& dir) const {
  for (const auto& [domain, enc] : encoders_) {
    const std::string sub = fs::join(dir, domain);
    fs::make_directories(sub);
    enc->encoder->save_assets(sub);
  }
}

TransferReport transfer_by_name(torch::nn::Module& from, torch::nn::Module& to) {
  TransferReport r;
  std::map<std::string, torch::Tensor> source;
  for (const auto& p : from.named_parameters(true)) source[p.key()] = p.value();
  for (const auto& b : from.named_buffers(true)) source[b.key()] = b.value();
  torch::NoGradGuard no_grad;
  auto take = [&](const std::string& name, torch::Tensor target) {
    const auto it = source.find(name);
    if (it == source.end()) {
      r.fresh.push_back(name);
    } else if (it->second.sizes() != target.sizes()) {
      r.mismatched.push_back(name);
    } else {
      target.copy_(it->second);
      r.loaded.push_back(name);
    }
  };
  for (const auto& p : to.named_parameters(true)) take(p.key(), p.value());
  for (const auto& b : to.named_buffers(true)) take(b.key(), b.value());
  return r;
}

LoadedGenerator load_generator(const std::string& path, const std::string& which) {
  const std::string ckpt = resolve_checkpoint(path, which);
  const CheckpointState state = read_checkpoint_state(ckpt);
  if (state.kind != "generator")
    throw UserError(ckpt + ": a checkpoint of model kind " + quote(state.kind.empty() ? "unknown" : state.kind) +
                    ", not a generator (model.kind generator)");
  const std::string config_path = fs::join(ckpt, "config.json");
  if (!fs::exists(config_path))
    throw UserError(config_path + ": no such file (the generator checkpoint is incomplete)");
  const std::string tok_dir = fs::join(ckpt, "tokenizers");
  if (!fs::exists(tok_dir))
    throw UserError(tok_dir + ": no such directory (the generator checkpoint lacks its tokenizers)");
  LoadedGenerator g;
  const auto doc = config::from_string(fs::read_file(config_path), config_path);
  g.config = doc.json;
  {
    config::Reader root(&doc.json, "", &doc.sources);
    if (!root.has("model")) throw UserError(config_path + ": no model section");
    root.section("model", g.options);
  }
  if (g.options.encoders.text.kind == "builtin") {
    const std::string words = fs::join(ckpt, "assets/text/words.txt");
    if (fs::exists(words)) g.options.encoders.text.vocab = words;
  }
  g.model = UnifiedModel(g.options);
  load_module(*g.model, fs::join(ckpt, "model.pt"));
  g.model->eval();
  g.tokenizers = std::make_shared<tokenizers::TokenizerSet>(tokenizers::TokenizerSet::load(tok_dir));
  const auto keys = g.tokenizers->keys();
  if (keys.empty()) throw UserError(tok_dir + ": the tokenizer set is empty");
  for (const auto& [part, domain] : keys) g.tokenizers->at(part, domain).model()->eval();
  auto& first = g.tokenizers->at(keys.front().first, keys.front().second);
  g.fps = first.fps();
  g.factor = first.factor();
  g.domains = g.model->domains();
  g.checkpoint = ckpt;
  g.step = state.step;
  return g;
}

}  // namespace ude2::generator
