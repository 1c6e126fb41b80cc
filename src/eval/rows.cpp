#include "eval/rows.h"

#include <cctype>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/error.h"
#include "core/fs.h"
#include "evaluators/evaluators.h"
#include "generator/synthesis.h"
#include "generator/unified.h"
#include "io/audio.h"
#include "render/figures.h"
#include "tokenizers/tokenizer.h"

namespace ude2::eval {

namespace {

// A tokenizer set for a tokenizer row: a set or tokenizer directory, a tokenizer run directory, or a generator
// checkpoint (its tokenizers/ folder).
tokenizers::TokenizerSet load_tokenizers(const std::string& path) {
  std::string dir = path;
  if (!fs::exists(fs::join(dir, "tokenizer.json")) && !fs::exists(fs::join(dir, "tokenizers.json"))) {
    if (fs::is_directory(fs::join(dir, "tokenizers"))) {
      dir = fs::join(dir, "tokenizers");
    } else {
      dir = resolve_checkpoint(path, "best");
      if (fs::is_directory(fs::join(dir, "tokenizers"))) dir = fs::join(dir, "tokenizers");
    }
  }
  return tokenizers::TokenizerSet::load(dir);
}

// Reconstructions of the reference clips through a tokenizer set (encode, decode to the same length, anchored at
// the clip's first root position and heading).
MotionSource tokenizer_source(const std::string& path, const std::string& domain) {
  auto set = std::make_shared<tokenizers::TokenizerSet>(load_tokenizers(path));
  return [set, domain](const std::vector<const Condition*>&, const std::vector<const MotionClip*>& ref, uint64_t) {
    std::vector<MotionClip> out;
    for (const auto* c : ref) {
      if (!c) throw UserError("eval: a tokenizer row needs ground-truth clips to reconstruct");
      const auto ids = set->encode(*c, domain);
      out.push_back(set->decode(ids, domain, c->num_frames(), set->anchor(*c, domain)));
    }
    return out;
  };
}

// Samples of a trained generator, one per condition: the checkpoint's "sample" section with the row's overrides;
// music and speech as long as their reference clip, text until the generator's EOS (caption 0, the caption the
// text-motion model embeds).
RowSource generator_source(const EvalRowOptions& row, const std::string& domain) {
  auto loaded = std::make_shared<generator::LoadedGenerator>(generator::load_generator(row.path));
  const std::string where = "eval.rows[" + row.name + "].sample";
  auto base = generator::synthesis_options_from(loaded->config.value("sample", Json::object()),
                                                loaded->checkpoint + "/config.json: sample");
  const auto options = generator::synthesis_options_from(row.sample, where, base);
  auto model = std::make_shared<generator::SynthesisModel>(generator::synthesis_model(*loaded));
  auto decode = std::make_shared<DecodeLog>();
  MotionSource produce = [loaded, model, options, domain, decode](const std::vector<const Condition*>& conditions,
                                                                  const std::vector<const MotionClip*>& reference,
                                                                  uint64_t seed) {
    std::vector<MotionClip> out;
    for (size_t i = 0; i < conditions.size(); ++i) {
      auto o = options;
      o.num_samples = 1;
      o.seed = static_cast<int64_t>((seed * 1000003ull + i) & 0x7fffffffffffull);
      o.seconds = 0.0;
      if (domain != "text" && reference[i]) {
        const auto& w = conditions[i]->waveform;
        o.seconds = reference[i]->duration();
        if (w.defined()) o.seconds = std::min(o.seconds, static_cast<double>(w.size(0)) / io::kAudioRate);
      }
      auto r = generator::synthesize(*model, *conditions[i], domain, o);
      decode->add(r.decode_paths);
      out.push_back(std::move(r.clips.at(0)));
    }
    return out;
  };
  return RowSource(std::move(produce), std::move(decode));
}

// Cosine similarity [N, N] of the rows of x [N, D].
torch::Tensor cosine_matrix(const torch::Tensor& x) {
  const auto n =
      torch::nn::functional::normalize(x.to(torch::kFloat), torch::nn::functional::NormalizeFuncOptions().dim(1));
  return torch::matmul(n, n.t());
}

}  // namespace

RowSource row_source(const EvalRowOptions& row, const std::string& domain) {
  if (row.source == "tokenizer") return tokenizer_source(row.path, domain);
  if (row.source == "generator") return generator_source(row, domain);
  throw UserError("eval.rows[" + row.name + "].source = " + quote(row.source) +
                  ": not a made row (expected tokenizer or generator)");
}

// Fig. 11: how the text-motion model and each generator row's condition encoder (e_c, the embedding the
// semantic loss shapes) see a set of captions. Returns the files written.
std::vector<std::string> write_caption_figures(const EvalTableOptions& o, const std::string& dir) {
  std::vector<std::string> written;
  const auto& captions = o.figure_captions;
  if (o.domain != "text" || captions.size() < 2) return written;
  torch::NoGradGuard no_grad;
  std::vector<Condition> conditions(captions.size());
  std::vector<const Condition*> ptrs;
  for (size_t i = 0; i < captions.size(); ++i) {
    conditions[i].domain = Domain::text;
    conditions[i].captions = {Caption{captions[i], "", 0, 0}};
    ptrs.push_back(&conditions[i]);
  }
  auto tm = evaluators::Evaluator::load(o.evaluators.text_motion);
  const std::string a = fs::join(dir, "fig11_text_motion.png");
  render::write_similarity_matrix(cosine_matrix(tm->embed_condition(ptrs)), captions, a,
                                  "Caption similarity: text-motion alignment model");
  written.push_back(a);
  for (const auto& row : o.rows) {
    if (row.source != "generator") continue;
    auto g = generator::load_generator(row.path);
    g.model->eval();
    const auto input = g.model->encode(ptrs, "text", 0);
    const auto e_c = g.model->generator->condition_embedding(g.model->generator->encoder->forward(input));
    std::string slug;
    for (char c : row.name)
      slug += std::isalnum(static_cast<unsigned char>(c)) ? static_cast<char>(std::tolower(c)) : '_';
    const std::string p = fs::join(dir, "fig11_" + slug + ".png");
    render::write_similarity_matrix(cosine_matrix(e_c), captions, p, "Caption similarity: e_c of " + row.name);
    written.push_back(p);
  }
  return written;
}

}  // namespace ude2::eval
