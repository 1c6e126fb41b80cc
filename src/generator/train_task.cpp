#include "generator/train_task.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>
#include <set>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "data/split.h"
#include "data/windows.h"
#include "evaluators/evaluators.h"
#include "generator/synthesis.h"
#include "io/bvh.h"
#include "train/distributed.h"
#include "train/options.h"

namespace ude2::generator {

// ----- validation of the config

void check(const UnifiedOptions& m, const GeneratorDataOptions& d) {
  generator::check(m.generator);
  if (d.infill_share > 0 && !m.generator.decoder.infill)
    throw UserError("data.infill_share: " + std::to_string(d.infill_share) +
                    " needs model.generator.decoder.infill: true (the memory rows of the kept suffix)");
  const auto domains = head_domains(m.generator);
  std::string list;
  for (const auto& x : domains) list += (list.empty() ? "" : ", ") + x;
  std::set<std::string> seen;
  for (size_t i = 0; i < d.domains.size(); ++i) {
    const std::string at = "data.domains[" + std::to_string(i) + "].domain";
    const auto& name = d.domains[i].domain;
    if (std::find(domains.begin(), domains.end(), name) == domains.end())
      throw UserError(at + ": " + quote(name) + " has no heads in model.generator.heads (domains with heads: " + list +
                      ")");
    if (!seen.insert(name).second) throw UserError(at + ": " + quote(name) + " is listed twice");
  }
  if (!m.tokenizers.is_object()) throw UserError("model.tokenizers: expected an object {\"part/domain\": DIR, ...}");
  std::set<std::string> keys;
  for (size_t i = 0; i < m.generator.heads.size(); ++i) {
    const auto key = m.generator.heads[i].key();
    keys.insert(key);
    if (!m.tokenizers.contains(key))
      throw UserError("model.tokenizers: no tokenizer for head " + quote(key) + " (model.generator.heads[" +
                      std::to_string(i) + "]); add \"" + key + "\": \"runs/tokenizers/...\"");
    if (!m.tokenizers[key].is_string() || m.tokenizers[key].get<std::string>().empty())
      throw UserError("model.tokenizers." + key + ": expected a tokenizer run or checkpoint directory (a string)");
  }
  for (auto it = m.tokenizers.begin(); it != m.tokenizers.end(); ++it)
    if (!keys.count(it.key()))
      throw UserError("model.tokenizers." + it.key() + ": no head " + quote(it.key()) + " in model.generator.heads");
  if (!m.motion_priors.is_object()) throw UserError("model.motion_priors: expected an object {\"domain\": DIR, ...}");
  for (auto it = m.motion_priors.begin(); it != m.motion_priors.end(); ++it) {
    if (std::find(domains.begin(), domains.end(), it.key()) == domains.end())
      throw UserError("model.motion_priors." + it.key() + ": " + quote(it.key()) +
                      " has no heads in model.generator.heads (domains with heads: " + list + ")");
    if (!it.value().is_string() || it.value().get<std::string>().empty())
      throw UserError("model.motion_priors." + it.key() +
                      ": expected a motion AE run or checkpoint directory (a string)");
  }
}

// ----- data

namespace {

struct Item {
  std::string name;
  Condition condition;                       // text: captions; audio: the window's waveform (no file)
  std::map<std::string, torch::Tensor> ids;  // part -> [T'] motion ids
  int64_t frames = 0;
  torch::Tensor anchor;  // [3] first-frame root translation
};

struct DomainItems {
  std::string domain;
  double weight = 1.0;
  bool windows = false;  // music / speech: windows cut out of longer clips (no EOS)
  std::vector<Item> train, val;
  torch::Tensor train_prior, val_prior;  // [N, dim] e_m per item (undefined without a prior)
};

std::string describe_condition(const Condition& c) {
  switch (c.domain) {
    case Domain::text: return c.captions.empty() ? std::string() : c.captions.front().text;
    case Domain::music: return "genre " + c.genre;
    case Domain::speech: return "speaker " + std::to_string(c.speaker);
  }
  return "";
}

}  // namespace

struct GeneratorTask::Data {
  std::vector<DomainItems> domains;
  std::vector<std::vector<MotionClip>> train_clips, val_clips;  // only kept until the prior has embedded them
};

namespace {

std::string ref_audio(const SampleRef& r) { return r.audio_path.empty() ? "no audio file" : r.audio_path; }

// Cut one clip into the items of its split (the whole text clip up to text_max_frames; audio clips in windows)
// and tokenize each once. `audio_source` names the clip's audio for errors.
void cut_items(const GeneratorDataOptions& data, DomainItems& dom, const std::string& split, const Sample& s,
               const std::string& audio_source, tokenizers::TokenizerSet& toks, std::vector<MotionClip>* keep_clips) {
  const int64_t t = s.clip.num_frames();
  if (t < data.min_frames || !s.clip.rotations.defined()) return;
  std::vector<std::pair<int64_t, int64_t>> spans;  // [begin, end)
  if (!dom.windows) {
    spans.emplace_back(0, std::min(t, data.text_max_frames));
  } else if (t <= data.window) {
    spans.emplace_back(0, t);
  } else {
    // Validation tiles without overlap; training windows hop by window_stride.
    const int64_t hop = split == "train" ? data.window_stride : data.window;
    for (int64_t b = 0; b + data.window <= t; b += hop) spans.emplace_back(b, b + data.window);
  }
  auto& out = split == "train" ? dom.train : dom.val;
  for (const auto& [b, e] : spans) {
    Item item;
    item.name = s.name + (dom.windows ? "@" + std::to_string(b) : "");
    const MotionClip clip = (b == 0 && e == t) ? s.clip : slice(s.clip, b, e);
    item.frames = e - b;
    item.anchor = clip.root_translation[0].clone();
    item.condition = s.condition;
    if (dom.windows) {
      if (!s.condition.waveform.defined() || s.condition.waveform.numel() == 0)
        throw UserError(s.name + ": " + dom.domain + " clip without audio (" + audio_source + ")");
      item.condition = crop_condition(s.condition, clip.fps, b, e);
    }
    item.ids = toks.encode(clip, dom.domain);
    if (keep_clips) keep_clips->push_back(clip);
    out.push_back(std::move(item));
  }
}

// The items of one split of one domain: clips parsed in parallel (or taken from `memory`), cut, tokenized once.
void load_items(const GeneratorDataOptions& data, DomainItems& dom, const std::string& split,
                tokenizers::TokenizerSet& toks, std::vector<MotionClip>* keep_clips,
                const std::vector<Sample>* memory) {
  const int64_t limit = split == "train" ? data.max_train_clips : data.max_val_clips;
  torch::NoGradGuard no_grad;
  if (memory) {
    int64_t n = 0;
    for (const auto& s : *memory)
      if (s.split == split && domain_name(s.condition.domain) == dom.domain && (limit <= 0 || n++ < limit))
        cut_items(data, dom, split, s, "in memory", toks, keep_clips);
    return;
  }
  SplitQuery q;
  q.datasets = data.datasets;
  q.split = split;
  q.domains = {parse_domain(dom.domain, "data.domains")};
  for (const auto& m : data.domains) q.synth_domains.push_back(parse_domain(m.domain, "data.domains"));
  q.load_audio = dom.windows;
  q.max_clips = limit;
  q.workers = data.load_workers;
  for_each_sample<Sample>(
      q, [](Sample&& s, const SampleRef&) { return std::move(s); },
      [&](Sample&& s, const SampleRef& ref) { cut_items(data, dom, split, s, ref_audio(ref), toks, keep_clips); });
}

}  // namespace

// ----- the task

GeneratorTask::GeneratorTask(UnifiedOptions model, GeneratorDataOptions data, uint64_t seed, std::string run_dir,
                             std::shared_ptr<const std::vector<Sample>> samples)
    : model_options_(std::move(model)), data_(std::move(data)), seed_(seed), run_dir_(std::move(run_dir)),
      samples_(std::move(samples)), items_(std::make_unique<Data>()) {
  if (data_.domains.empty())
    for (const auto& d : head_domains(model_options_.generator)) data_.domains.push_back({d, 1.0});
  generator::check(model_options_, data_);
  if (!samples_ && data_.datasets.empty()) throw UserError("data.datasets: empty; expected at least one dataset");
  load_tokenizers();
  load_data();
  build_model();
  embed_priors();
  start_epoch(0, seed_);
}

// ----- the phases of construction

// One frozen tokenizer per head, checked against the head's codebook size and code width.
void GeneratorTask::load_tokenizers() {
  const auto& heads = model_options_.generator.heads;
  tokenizers_ = std::make_shared<tokenizers::TokenizerSet>();
  for (size_t i = 0; i < heads.size(); ++i) {
    const auto& h = heads[i];
    const std::string key = h.key();
    const std::string at = "model.tokenizers." + key;
    const std::string dir = model_options_.tokenizers[key].get<std::string>();
    std::string ckpt = dir;  // a tokenizer directory as it is, else a run's best checkpoint
    if (!fs::exists(fs::join(dir, "tokenizer.json"))) {
      try {
        ckpt = resolve_checkpoint(dir, "best");
      } catch (const UserError& e) {
        throw UserError(at + ": " + e.what());
      }
    }
    auto tok = tokenizers::Tokenizer::load(ckpt);
    if (tok->part().name != h.part || tok->domain() != h.domain)
      throw UserError(at + ": " + ckpt + " is the tokenizer of " + tok->part().name + "/" + tok->domain() + ", not " +
                      key);
    const std::string hat = "model.generator.heads[" + std::to_string(i) + "]";
    if (tok->codebook_size() != h.codebook_size)
      throw UserError(hat + ".codebook_size: " + std::to_string(h.codebook_size) + ", but the tokenizer " + ckpt +
                      " has " + std::to_string(tok->codebook_size()) + " codes");
    if (tok->options().quantizer.dim != h.code_dim)
      throw UserError(hat + ".code_dim: " + std::to_string(h.code_dim) + ", but the tokenizer " + ckpt + " has " +
                      std::to_string(tok->options().quantizer.dim) + "-D codes");
    tok->model()->eval();
    for (auto& p : tok->model()->parameters()) p.requires_grad_(false);
    tokenizers_->add(std::move(tok), ckpt);
  }
  const auto& lead = tokenizers_->at(heads.front().part, heads.front().domain);
  const int64_t factor = lead.factor();
  const auto& decoder = model_options_.generator.decoder;
  if (!decoder.aligned_domains.empty() &&
      std::abs(decoder.token_rate - lead.fps() / static_cast<double>(factor)) > 1e-6)
    throw UserError(
        "model.generator.decoder.token_rate: " + fmt::format("{}", decoder.token_rate) + ", but the tokenizers give " +
        fmt::format("{} fps / {} frames per token = {}", lead.fps(), factor, lead.fps() / static_cast<double>(factor)) +
        " tokens per second");
}

// Every domain's items of both splits, cut and tokenized once (and their clips kept for the prior).
void GeneratorTask::load_data() {
  const auto& heads = model_options_.generator.heads;
  const int64_t factor = tokenizers_->at(heads.front().part, heads.front().domain).factor();
  items_->train_clips.resize(data_.domains.size());
  items_->val_clips.resize(data_.domains.size());
  for (size_t i = 0; i < data_.domains.size(); ++i) {
    DomainItems dom;
    dom.domain = data_.domains[i].domain;
    dom.weight = data_.domains[i].weight;
    dom.windows = dom.domain != "text";
    const bool want_prior = !motion_prior_of(model_options_, dom.domain).empty();
    load_items(data_, dom, "train", *tokenizers_, want_prior ? &items_->train_clips[i] : nullptr, samples_.get());
    load_items(data_, dom, "val", *tokenizers_, want_prior ? &items_->val_clips[i] : nullptr, samples_.get());
    if (dom.train.empty())
      throw UserError("data.domains[" + std::to_string(i) + "]: no training clips of domain " + quote(dom.domain) +
                      " of at least " + std::to_string(data_.min_frames) + " frames in data.datasets");
    if (dom.windows && data_.window / factor + 1 > model_options_.generator.decoder.max_tokens)
      throw UserError("data.window: " + std::to_string(data_.window) +
                      " frames give more tokens than "
                      "model.generator.decoder.max_tokens " +
                      std::to_string(model_options_.generator.decoder.max_tokens));
    log::info("data", "generator {}: {} training {} and {} validation {} (weight {})", dom.domain, dom.train.size(),
              dom.windows ? "windows" : "clips", dom.val.size(), dom.windows ? "windows" : "clips", dom.weight);
    items_->domains.push_back(std::move(dom));
  }
  if (data_.text_max_frames / factor + 2 > model_options_.generator.decoder.max_tokens)
    throw UserError("data.text_max_frames: " + std::to_string(data_.text_max_frames) +
                    " frames give more tokens than "
                    "model.generator.decoder.max_tokens " +
                    std::to_string(model_options_.generator.decoder.max_tokens));
}

// The model: the word vocabulary of the previous stage (ids must keep their meaning) or of the captions, the
// previous stage's parameters by name, and the tokenizers' codebooks as the heads' embeddings.
void GeneratorTask::build_model() {
  const auto& heads = model_options_.generator.heads;
  std::string init_ckpt;
  if (!model_options_.init_from.empty()) {
    try {
      init_ckpt = resolve_checkpoint(model_options_.init_from, "best");
    } catch (const UserError& e) {
      throw UserError("model.init_from: " + std::string(e.what()));
    }
    const std::string words = fs::join(init_ckpt, "assets/text/words.txt");
    if (model_options_.encoders.text.kind == "builtin" && model_options_.encoders.text.vocab.empty() &&
        fs::exists(words))
      model_options_.encoders.text.vocab = words;
  }
  std::vector<std::string> captions;
  for (const auto& dom : items_->domains)
    if (dom.domain == "text")
      for (const auto& it : dom.train)
        for (const auto& c : it.condition.captions) captions.push_back(c.text);
  model_ = UnifiedModel(model_options_, captions);

  if (!init_ckpt.empty()) {
    LoadedGenerator prev = load_generator(init_ckpt);
    init_report_ = transfer_by_name(*prev.model, *model_);
    std::set<std::string> groups;  // new parameters summarised by module ("generator.decoder.head_torso_music")
    for (const auto& n : init_report_.fresh) {
      const auto a = n.find('.');
      const auto b = a == std::string::npos ? a : n.find('.', a + 1);
      const auto c = b == std::string::npos ? b : n.find('.', b + 1);
      groups.insert(n.substr(0, c));
    }
    std::string fresh;
    for (const auto& g : groups) fresh += (fresh.empty() ? "" : ", ") + g;
    log::info("init", "init_from {}: loaded {} tensors by name, {} new ({}), {} of another shape", init_ckpt,
              init_report_.loaded.size(), init_report_.fresh.size(), fresh.empty() ? "none" : fresh,
              init_report_.mismatched.size());
    for (const auto& n : init_report_.mismatched) log::warn("init", "shape differs, left as initialised: {}", n);
  }
  for (const auto& h : heads)
    model_->generator->set_codebook(h.part, h.domain,
                                    tokenizers_->at(h.part, h.domain).model()->quantizer()->codebook().detach());
}

// e_m of every item, once (the priors are frozen): each domain by its own prior, each prior loaded once.
void GeneratorTask::embed_priors() {
  std::map<std::string, evaluators::MotionPrior> priors;
  const auto& sem = model_options_.generator.semantic;
  const int64_t expect = sem.motion_dim > 0 ? sem.motion_dim : model_options_.generator.transformer.d_model;
  for (size_t i = 0; i < items_->domains.size(); ++i) {
    auto& dom = items_->domains[i];
    const std::string path = motion_prior_of(model_options_, dom.domain);
    if (path.empty()) {
      if (sem.weight > 0)
        log::info("data", "generator {}: no motion prior, the semantic enhancement term is off", dom.domain);
      continue;
    }
    const std::string key = model_options_.motion_priors.contains(dom.domain) ? "model.motion_priors." + dom.domain
                                                                              : std::string("model.motion_prior");
    if (!priors.count(path)) {
      auto prior = evaluators::MotionPrior::load(path);
      if (prior.dim() != expect)
        throw UserError(key + ": the motion prior " + path + " embeds into " + std::to_string(prior.dim()) +
                        "-D, but model.generator.semantic.motion_dim " + std::to_string(sem.motion_dim) +
                        " gives e_c of width " + std::to_string(expect) + "; set motion_dim to " +
                        std::to_string(prior.dim()));
      priors.emplace(path, std::move(prior));
    }
    auto& prior = priors.at(path);
    torch::NoGradGuard no_grad;
    auto embed_all = [&](std::vector<MotionClip>& clips) {
      std::vector<torch::Tensor> rows;
      for (size_t b = 0; b < clips.size(); b += 64) {
        std::vector<MotionClip> chunk(clips.begin() + static_cast<long>(b),
                                      clips.begin() + static_cast<long>(std::min(clips.size(), b + 64)));
        rows.push_back(prior.embed_motion(chunk).to(torch::kFloat).cpu());
      }
      clips.clear();
      clips.shrink_to_fit();
      return rows.empty() ? torch::Tensor() : torch::cat(rows);
    };
    dom.train_prior = embed_all(items_->train_clips[i]);
    dom.val_prior = embed_all(items_->val_clips[i]);
    log::info("data", "generator {}: motion prior {}: e_m ({}-D) of every item computed", dom.domain, path,
              prior.dim());
  }
}

GeneratorTask::~GeneratorTask() = default;

std::vector<torch::Tensor> GeneratorTask::trainable_parameters() {
  std::vector<torch::Tensor> out;
  for (const auto& p : model_->parameters())
    if (p.requires_grad()) out.push_back(p);
  return out;
}

int64_t GeneratorTask::steps_per_epoch() const { return static_cast<int64_t>(plan_.size()); }

void GeneratorTask::start_epoch(int64_t epoch, uint64_t seed) {
  noise_seed_ = seed ^ (static_cast<uint64_t>(epoch) * 0x9E3779B97F4A7C15ULL) ^ 0x5EEDULL;
  std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ULL + static_cast<uint64_t>(epoch) * 1000003ULL + 11ULL);
  const auto& doms = items_->domains;
  std::vector<std::vector<int64_t>> order(doms.size());
  std::vector<size_t> cursor(doms.size(), 0);
  std::vector<double> weights;
  int64_t total = 0;
  for (size_t d = 0; d < doms.size(); ++d) {
    order[d].resize(doms[d].train.size());
    std::iota(order[d].begin(), order[d].end(), 0);
    std::shuffle(order[d].begin(), order[d].end(), rng);
    weights.push_back(doms[d].weight);
    total += static_cast<int64_t>(doms[d].train.size());
  }
  const int64_t steps = std::max<int64_t>(1, total / data_.batch_size);
  std::discrete_distribution<size_t> pick(weights.begin(), weights.end());
  plan_.clear();
  for (int64_t s = 0; s < steps; ++s) {
    const size_t d = pick(rng);
    const size_t n = order[d].size();
    const size_t b = std::min<size_t>(n, static_cast<size_t>(data_.batch_size));
    if (cursor[d] + b > n) {
      std::shuffle(order[d].begin(), order[d].end(), rng);
      cursor[d] = 0;
    }
    plan_.emplace_back(d, std::vector<int64_t>(order[d].begin() + static_cast<long>(cursor[d]),
                                               order[d].begin() + static_cast<long>(cursor[d] + b)));
    cursor[d] += b;
  }
}

const std::string& GeneratorTask::batch_domain(int64_t index) const {
  return items_->domains.at(plan_.at(static_cast<size_t>(index)).first).domain;
}

namespace {
struct Batch {
  ConditionInput condition;
  std::map<std::string, torch::Tensor> input, target;
};

// `noise` > 0: the inputs are corrupted with Vocabulary::corrupt from `rng` (training only).
Batch make_batch(UnifiedModel& model, const DomainItems& dom, const std::vector<Item>& items,
                 const std::vector<int64_t>& rows, int64_t caption, double noise = 0.0,
                 std::mt19937_64* rng = nullptr) {
  std::vector<const Condition*> conds;
  std::map<std::string, std::vector<torch::Tensor>> ids;
  for (const int64_t r : rows) {
    const Item& it = items.at(static_cast<size_t>(r));
    conds.push_back(&it.condition);
    for (const auto& [part, t] : it.ids) ids[part].push_back(t);
  }
  Batch b;
  b.condition = model->encode(conds, dom.domain, caption);
  for (const auto& part : model->generator->parts(dom.domain)) {
    const auto v = model->generator->vocabulary(part, dom.domain);
    const auto tf = v.teacher_forcing(ids.at(part), /*add_eos=*/!dom.windows);
    const auto input = noise > 0.0 && rng ? v.corrupt(tf.input, noise, *rng) : tf.input;
    // On the device of the encoded condition (the model's: run.device).
    b.input[part] = input.to(b.condition.states.device());
    b.target[part] = tf.target.to(b.condition.states.device());
  }
  return b;
}

// data.infill_share: cut that share of the batch's rows at a uniform token (their suffix ids [B, T] and the kept
// positions `valid` [B, T]) and drop the kept targets from the loss. `rng`: the step's own stream.
void cut_for_infill(UnifiedModel& model, double share, Batch& b, const std::string& domain, std::mt19937_64& rng,
                    std::map<std::string, torch::Tensor>& suffix, torch::Tensor& valid) {
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const auto parts = model->generator->parts(domain);
  const auto& lead = b.target.at(parts.front());
  const int64_t rows = lead.size(0), t = lead.size(1);
  const int64_t k = model->generator->vocabulary(parts.front(), domain).codebook_size;
  const auto motion = (lead < k).to(torch::kCPU);  // targets that are motion codes (not EOS or PAD)
  const auto counts = motion.sum(1);
  auto keep = torch::zeros({rows, t}, torch::kBool);
  for (int64_t r = 0; r < rows; ++r) {
    const int64_t n = counts[r].item<int64_t>();
    if (n < 2 || unit(rng) >= share) continue;
    const int64_t cut = 1 + static_cast<int64_t>(unit(rng) * static_cast<double>(n - 1));  // [1, n)
    keep[r].narrow(0, cut, t - cut).copy_(motion[r].narrow(0, cut, t - cut));
  }
  valid = keep.to(lead.device());
  for (const auto& p : parts) {
    const int64_t pad = model->generator->vocabulary(p, domain).pad();
    suffix[p] = b.target.at(p);
    b.target[p] = b.target.at(p).masked_fill(valid, pad);  // the kept tokens leave the loss
  }
}

}  // namespace

Losses GeneratorTask::step(int64_t index) {
  const auto& [d, batch_rows] = plan_.at(static_cast<size_t>(index));
  const DomainItems& dom = items_->domains[d];
  const auto rows = local_part(batch_rows, shard_);  // this rank's part of the global batch
  // The corruption's stream: a function of the run's seed, the epoch, the step and the rank, so a resumed or
  // repeated run corrupts the same tokens.
  std::mt19937_64 noise_rng(noise_seed_ ^ (static_cast<uint64_t>(index) * 0xBF58476D1CE4E5B9ULL) ^
                            (static_cast<uint64_t>(shard_.rank) * 0x94D049BB133111EBULL));
  Batch b = make_batch(model_, dom, dom.train, rows, -1, data_.input_noise, &noise_rng);
  std::map<std::string, torch::Tensor> suffix;
  torch::Tensor suffix_valid;
  if (data_.infill_share > 0) {
    // Its own stream (run seed, epoch, step, rank), so the cuts do not move the token corruption's draws.
    std::mt19937_64 cut_rng(noise_seed_ ^ 0x1F1F1F1FULL ^ (static_cast<uint64_t>(index) * 0xD6E8FEB86659FD93ULL) ^
                            (static_cast<uint64_t>(shard_.rank) * 0xA0761D6478BD642FULL));
    cut_for_infill(model_, data_.infill_share, b, dom.domain, cut_rng, suffix, suffix_valid);
  }
  const auto out = model_->generator->forward(b.condition, b.input, suffix, suffix_valid);
  torch::Tensor e_m;
  if (dom.train_prior.defined())
    e_m = dom.train_prior.index_select(0, torch::tensor(rows, torch::kLong)).to(b.condition.states.device());
  const auto l = model_->generator->losses(out, b.target, e_m);
  Losses losses;
  losses.total = l.total;
  losses.parts["token"] = l.token.detach();
  if (e_m.defined()) losses.parts["semantic"] = l.semantic.detach();
  return losses;
}

Metrics GeneratorTask::after_step(int64_t step) {
  step_ = step;
  return {};
}

Metrics GeneratorTask::teacher_forced_metrics() {
  Metrics m;
  double loss_sum = 0.0, acc_sum = 0.0;
  int64_t counted = 0;
  for (const auto& dom : items_->domains) {
    const auto& items = dom.val.empty() ? dom.train : dom.val;
    double ce = 0.0, correct = 0.0, tokens = 0.0;
    // This rank's shard of the items; the sums are added over the ranks below, so every rank returns the
    // figures of the whole validation set.
    const auto [lo, hi] = shard_range(static_cast<int64_t>(items.size()), shard_);
    for (auto s = static_cast<size_t>(lo); s < static_cast<size_t>(hi); s += static_cast<size_t>(data_.batch_size)) {
      std::vector<int64_t> rows;
      for (size_t r = s; r < std::min(static_cast<size_t>(hi), s + static_cast<size_t>(data_.batch_size)); ++r)
        rows.push_back(static_cast<int64_t>(r));
      Batch b = make_batch(model_, dom, items, rows, 0);
      const auto out = model_->generator->forward(b.condition, b.input);
      for (const auto& [part, logits] : out.logits) {
        const auto target = b.target.at(part).reshape({-1});
        const int64_t pad = model_->generator->vocabulary(part, dom.domain).pad();
        const auto flat = logits.reshape({-1, logits.size(2)});
        const auto real = target != pad;
        ce +=
            torch::nn::functional::cross_entropy(
                flat, target, torch::nn::functional::CrossEntropyFuncOptions().ignore_index(pad).reduction(torch::kSum))
                .item<double>();
        correct += ((flat.argmax(1) == target) & real).sum().item<double>();
        tokens += real.sum().item<double>();
      }
    }
    auto sums = torch::tensor(std::vector<double>{ce, correct, tokens}, torch::kDouble);
    dist::all_reduce_sum(sums);
    ce = sums[0].item<double>();
    correct = sums[1].item<double>();
    tokens = sums[2].item<double>();
    const double loss = ce / std::max(1.0, tokens), acc = correct / std::max(1.0, tokens);
    m["val_loss_" + dom.domain] = loss;
    m["val_acc_" + dom.domain] = acc;
    loss_sum += loss;
    acc_sum += acc;
    ++counted;
  }
  m["val_loss"] = loss_sum / std::max<int64_t>(1, counted);
  m["val_acc"] = acc_sum / std::max<int64_t>(1, counted);
  return m;
}

// A few greedy samples of each domain's first validation items, decoded by the tokenizers into BVH under
// <run>/samples/step_N/ with index.txt naming their conditions.
void GeneratorTask::write_samples() {
  const std::string dir = fs::join(run_dir_, "samples/step_" + std::to_string(step_));
  fs::make_directories(dir);
  std::string index;
  int64_t written = 0;
  for (const auto& dom : items_->domains) {
    const auto& items = dom.val.empty() ? dom.train : dom.val;
    std::vector<int64_t> rows;
    for (int64_t r = 0; r < std::min<int64_t>(data_.samples, static_cast<int64_t>(items.size())); ++r)
      rows.push_back(r);
    if (rows.empty()) continue;
    std::vector<const Condition*> conds;
    for (const auto r : rows) conds.push_back(&items[static_cast<size_t>(r)].condition);
    const auto condition = model_->encode(conds, dom.domain, 0);
    const auto parts = model_->generator->parts(dom.domain);
    const auto& lead_tok = tokenizers_->at(parts.front(), dom.domain);
    GenerateOptions go;
    go.sampling.kind = "greedy";
    if (dom.windows) {
      go.length = items[0].ids.at(parts.front()).size(0);
    } else {
      go.max_tokens = data_.text_max_frames / lead_tok.factor() + 1;
    }
    const auto res = model_->generator->generate(condition, go);
    for (size_t i = 0; i < rows.size(); ++i) {
      const Item& it = items[static_cast<size_t>(rows[i])];
      tokenizers::PartTokens ids;
      bool empty = false;
      for (const auto& part : parts) {
        ids[part] = model_->generator->vocabulary(part, dom.domain).strip(res.ids.at(part)[static_cast<int64_t>(i)]);
        empty = empty || ids[part].numel() == 0;
      }
      if (empty) continue;
      const MotionClip clip = tokenizers_->decode(ids, dom.domain, -1, it.anchor);
      const std::string file = dom.domain + "_" + std::to_string(i) + ".bvh";
      io::write_bvh(fs::join(dir, file), clip);
      index += file + "\t" + it.name + "\t" + std::to_string(clip.num_frames()) + " frames\t" +
               describe_condition(it.condition) + "\n";
      ++written;
    }
  }
  fs::write_file_atomic(fs::join(dir, "index.txt"), index);
  log::info("samples", "step {}: {} greedy samples (BVH) in {} (conditions in index.txt)", step_, written, dir);
}

Metrics GeneratorTask::validate() {
  Metrics m = teacher_forced_metrics();
  if (data_.samples > 0 && !run_dir_.empty() && dist::is_main()) write_samples();  // rank 0 writes
  return m;
}

void GeneratorTask::save_files(const std::string& dir) {
  tokenizers_->save(fs::join(dir, "tokenizers"));
  model_->save_assets(fs::join(dir, "assets"));
}

// ----- the planner

TaskPlan plan_generator(const ExperimentConfig& cfg, const config::Document& doc) {
  const uint64_t seed = static_cast<uint64_t>(cfg.run.seed);
  const std::string run_dir = cfg.run.out_dir;
  TaskPlan plan = plan_kind(
      doc, UnifiedOptions{}, GeneratorDataOptions{},
      [&](UnifiedOptions& m, GeneratorDataOptions& d) {
        require_datasets(d.datasets.size(), doc);
        if (d.domains.empty())
          for (const auto& x : head_domains(m.generator)) d.domains.push_back({x, 1.0});
        check(m, d);
        synthesis_options_from(cfg.sample, "sample", {}, /*strict=*/true);
      },
      [seed, run_dir](const UnifiedOptions& m, const GeneratorDataOptions& d, const Json&) {
        return std::make_unique<GeneratorTask>(m, d, seed, run_dir);
      });
  plan.metrics = {"val_loss", "val_acc"};
  for (const auto& mix : plan.options["data"]["domains"]) {
    const std::string domain = mix.at("domain").get<std::string>();
    plan.metrics.push_back("val_loss_" + domain);
    plan.metrics.push_back("val_acc_" + domain);
  }
  return plan;
}

}  // namespace ude2::generator
