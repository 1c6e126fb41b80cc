#include "official/import.h"

#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <regex>
#include <set>
#include <sstream>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/sha256.h"
#include "evaluators/evaluator_models.h"
#include "generator/unified.h"
#include "io/npy.h"
#include "io/torch_file.h"
#include "io/yaml.h"
#include "motion/parts.h"
#include "motion/skeleton.h"
#include "tokenizers/tokenizer.h"

namespace ude2::official {

namespace {

// ---- the YAML config ----------------------------------------------------------------------------------------

struct Config {
  Json root;
  std::string path;
};

// The value at a dotted key path; UserError naming the file, the path and the keys that are there.
const Json& at(const Config& c, const std::string& dotted) {
  const Json* j = &c.root;
  std::string walked;
  size_t start = 0;
  while (start <= dotted.size()) {
    const size_t dot = dotted.find('.', start);
    const std::string key = dotted.substr(start, dot == std::string::npos ? std::string::npos : dot - start);
    const std::string here = walked.empty() ? key : walked + "." + key;
    if (!j->is_object() || !j->contains(key)) {
      std::string keys;
      if (j->is_object())
        for (const auto& [k, v] : j->items()) keys += (keys.empty() ? "" : ", ") + k;
      throw UserError(c.path + ": " + here + ": missing" +
                      (j->is_object() ? " (" + (walked.empty() ? std::string("top level") : walked) +
                                            " has: " + (keys.empty() ? "nothing" : keys) + ")"
                                      : " (" + walked + " is not a mapping)"));
    }
    j = &(*j)[key];
    walked = here;
    if (dot == std::string::npos) break;
    start = dot + 1;
  }
  return *j;
}

void allow_only(const Config& c, const std::string& where, const std::set<std::string>& allowed) {
  const Json& j = at(c, where);
  if (!j.is_object()) throw UserError(c.path + ": " + where + ": expected a mapping");
  for (const auto& [k, v] : j.items()) {
    if (allowed.count(k)) continue;
    std::string list;
    for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
    throw UserError(c.path + ": " + where + "." + k + ": unknown key (allowed: " + list + ")");
  }
}

int64_t int_at(const Config& c, const std::string& where, int64_t lo = 1, int64_t hi = int64_t{1} << 30) {
  return config::json_int(at(c, where), c.path + ": " + where, lo, hi);
}

std::vector<int64_t> ints_at(const Config& c, const std::string& where) {
  const Json& j = at(c, where);
  if (!j.is_array() || j.empty()) throw UserError(c.path + ": " + where + ": expected a list of widths");
  std::vector<int64_t> out;
  for (size_t i = 0; i < j.size(); ++i)
    out.push_back(config::json_int(j[i], c.path + ": " + where + "[" + std::to_string(i) + "]", 1, 1 << 20));
  return out;
}

std::string string_at(const Config& c, const std::string& where) {
  const Json& j = at(c, where);
  if (!j.is_string()) throw UserError(c.path + ": " + where + ": expected a string");
  return j.get<std::string>();
}

void expect_name(const Config& c, const std::string& where, const std::set<std::string>& names) {
  const std::string name = string_at(c, where);
  if (names.count(name)) return;
  std::string list;
  for (const auto& n : names) list += (list.empty() ? "" : ", ") + n;
  throw UserError(c.path + ": " + where + ": " + quote(name) + " is not a network ude2 imports (expected " + list +
                  ")");
}

tokenizers::VqVaeOptions seqvq_options_of(const Config& c, const std::string& where) {
  const std::string enc = where + ".vqencoder", dec = where + ".vqdecoder", quant = where + ".quantizer";
  allow_only(c, where, {"vqencoder", "vqdecoder", "quantizer"});
  // The official VQEncoderV1 takes hidden_dim, num_layers, num_heads, dropout and activation and uses none.
  allow_only(c, enc,
             {"arch_path", "arch_name", "input_size", "channels", "n_down", "hidden_dim", "num_layers", "num_heads",
              "dropout", "activation"});
  allow_only(c, dec,
             {"arch_path", "arch_name", "input_size", "channels", "n_resblk", "n_up", "hidden_dims", "num_layers",
              "num_heads", "dropout", "activation", "unet_channels"});
  allow_only(c, quant, {"arch_path", "arch_name", "n_e", "e_dim", "beta"});
  expect_name(c, enc + ".arch_name", {"VQEncoderV1"});
  expect_name(c, dec + ".arch_name", {"VQDecoderV1", "VQDecoderV2", "VQDecoderV3"});
  expect_name(c, quant + ".arch_name", {"Quantizer"});

  tokenizers::VqVaeOptions o;
  o.architecture = "seqvq";
  o.canonical_facing = false;
  o.input_dim = int_at(c, enc + ".input_size");
  o.quantizer.codebook_size = int_at(c, quant + ".n_e", 2);
  o.quantizer.dim = int_at(c, quant + ".e_dim");
  const Json& beta = at(c, quant + ".beta");
  if (!beta.is_number() || beta.get<double>() < 0)
    throw UserError(c.path + ": " + quant + ".beta = " + beta.dump() + ": expected a number >= 0");
  o.quantizer.commit_beta = beta.get<double>();
  o.quantizer.init = "uniform";
  auto& s = o.seqvq;
  s.encoder_channels = ints_at(c, enc + ".channels");
  o.down_layers = int_at(c, enc + ".n_down", 0, 6);
  if (o.down_layers != static_cast<int64_t>(s.encoder_channels.size()))
    throw UserError(c.path + ": " + enc + ".n_down: " + std::to_string(o.down_layers) + " with " +
                    std::to_string(s.encoder_channels.size()) + " channels; the official encoder asserts they match");
  const std::string arch = string_at(c, dec + ".arch_name");
  s.decoder = arch == "VQDecoderV1" ? "v1" : arch == "VQDecoderV2" ? "v2" : "v3";
  s.decoder_channels = ints_at(c, dec + ".channels");
  s.decoder_res_blocks = int_at(c, dec + ".n_resblk", 0, 16);
  const int64_t up = int_at(c, dec + ".n_up", 0, 6);
  if (up + 1 != static_cast<int64_t>(s.decoder_channels.size()))
    throw UserError(c.path + ": " + dec + ".n_up: " + std::to_string(up) + " with " +
                    std::to_string(s.decoder_channels.size()) + " channels; the official decoder asserts n_up + 1");
  if (up != o.down_layers)
    throw UserError(c.path + ": " + dec + ".n_up: " + std::to_string(up) + " up stages against " +
                    std::to_string(o.down_layers) + " down stages; ude2 decodes tokens to frames by one factor");
  const int64_t dec_in = int_at(c, dec + ".input_size");
  if (dec_in != o.quantizer.dim)
    throw UserError(c.path + ": " + dec + ".input_size: " + std::to_string(dec_in) + ", expected the code width " +
                    quant + ".e_dim (" + std::to_string(o.quantizer.dim) + ")");
  if (at(c, dec).contains("unet_channels")) s.unet_channels = ints_at(c, dec + ".unet_channels");
  if (s.decoder == "v3") {
    s.transformer_ffn = int_at(c, dec + ".hidden_dims");
    s.transformer_layers = int_at(c, dec + ".num_layers", 1, 64);
    s.transformer_heads = int_at(c, dec + ".num_heads", 1, 64);
    if (string_at(c, dec + ".activation") != "gelu")
      throw UserError(c.path + ": " + dec + ".activation: " + quote(string_at(c, dec + ".activation")) +
                      "; the transformer of VQDecoderV3 is imported with gelu");
  }
  o.two_stage = s.decoder != "v1";
  try {
    tokenizers::check_seqvq(s, o.input_dim, o.quantizer.dim, o.down_layers);
  } catch (const UserError& e) {
    throw UserError(c.path + ": " + where + ": " + e.what());
  }
  return o;
}

// ---- tensor names ---------------------------------------------------------------------------------------------

// (official prefix within a module's state dict, ude2 prefix) per module and decoder version.
std::vector<std::pair<std::string, std::string>> prefixes(const std::string& module, const std::string& decoder) {
  if (module == "vqencoder") return {{"main.", "encoder."}};
  if (module == "quantizer") return {{"embedding.weight", "quantizer.codebook"}};
  if (decoder == "v1") return {{"main.", "decoder."}};
  if (decoder == "v2") return {{"convs.", "decoder."}, {"convs_2.", "refiner."}};
  return {{"convs.", "decoder."},
          {"s2g_linear.", "refiner.s2g_linear."},
          {"transformer.", "refiner.transformer."},
          {"position_encoding.", "refiner.position_encoding."},
          {"final.", "refiner.final."}};
}

bool starts_with(const std::string& s, const std::string& p) { return s.compare(0, p.size(), p) == 0; }

// Tensors of ude2's VQ-VAE that the official modules do not have: usage counters and the root statistics (the
// identity for the official, un-normalised features).
bool ude2_only(const std::string& name) {
  static const std::set<std::string> names = {"quantizer.usage",    "quantizer.usage_pos", "quantizer.initialised",
                                              "quantizer.ema_size", "quantizer.ema_sum",   "offsets_mean",
                                              "offsets_std",        "global_mean",         "global_std"};
  return names.count(name) > 0;
}

}  // namespace

std::string tokenizer_tensor_name(const std::string& module, const std::string& key, const std::string& decoder) {
  // ResBlock's Sequential "model" (conv, LeakyReLU, conv) is conv1 and conv2 here.
  static const std::regex first("(^|\\.)model\\.0\\."), second("(^|\\.)model\\.2\\.");
  for (const auto& [from, to] : prefixes(module, decoder)) {
    if (!starts_with(key, from)) continue;
    std::string rest = key.substr(from.size());
    rest = std::regex_replace(std::regex_replace(rest, first, "$1conv1."), second, "$1conv2.");
    return to + rest;
  }
  return "";
}

std::string official_tensor_name(const std::string& ude2_name, const std::string& decoder, std::string& module) {
  for (const char* m : {"vqencoder", "vqdecoder", "quantizer"}) {
    for (const auto& [from, to] : prefixes(m, decoder)) {
      if (!starts_with(ude2_name, to)) continue;
      std::string rest = ude2_name.substr(to.size());
      rest = std::regex_replace(rest, std::regex("(^|\\.)conv1\\."), "$1model.0.");
      rest = std::regex_replace(rest, std::regex("(^|\\.)conv2\\."), "$1model.2.");
      module = m;
      return from + rest;
    }
  }
  module.clear();
  return "";
}

tokenizers::VqVaeOptions seqvq_options(const Json& section, const std::string& where) {
  Config c{Json{{"section", section}}, where};
  return seqvq_options_of(c, "section");
}

namespace {

// ---- files --------------------------------------------------------------------------------------------------

// A released path of the config ("pretrained_models/vqvae/t2m/vqvae_best.pth") relative to the released folder.
std::string released_relative(const std::string& path) {
  const std::string prefix = "pretrained_models/";
  return starts_with(path, prefix) ? path.substr(prefix.size()) : path;
}

struct LoadedFile {
  io::PickleValue object;
  std::string sha256;
  std::set<std::string> used;  // top-level entries taken as weights
};

// Where the released files come from: the folder, or a manifest of their tensors (random weights).
struct Source {
  std::string from;
  Json manifest;
  std::string manifest_path;
  uint64_t seed = 1;
  std::string path_of(const std::string& config_path) const {
    const std::string rel = released_relative(config_path);
    return manifest_path.empty() ? fs::join(from, rel) : manifest_path + ":" + rel;
  }
};

// "float32[512, 75, 4]" -> a tensor of that shape: N(0, 0.02) (N(0, 1) for a codebook, ones for a norm's weight),
// seeded by the seed and the name, so every import of a manifest writes the same model.
torch::Tensor manifest_tensor(const std::string& spec, const std::string& name, const std::string& where,
                              uint64_t seed) {
  static const std::regex form("^(float32|float64|float16)\\[([0-9, ]*)\\]$");
  std::smatch m;
  if (!std::regex_match(spec, m, form))
    throw UserError(where + ": " + name + ": " + quote(spec) +
                    ", expected a float dtype and a shape, e.g. float32[512, 75]");
  std::vector<int64_t> shape;
  std::stringstream dims(m[2].str());
  for (std::string d; std::getline(dims, d, ',');)
    if (d.find_first_not_of(' ') != std::string::npos) shape.push_back(std::stoll(d));
  torch::Generator gen = at::detail::createCPUGenerator(seed ^ std::hash<std::string>{}(name));
  if (std::regex_search(name, std::regex("(^|\\.)(ln[0-9a-z_]*|norm[0-9]*)\\.weight$"))) return torch::ones(shape);
  const double scale = std::regex_search(name, std::regex("quantizer\\.embedding\\.weight$")) ? 1.0 : 0.02;
  return at::normal(0.0, scale, shape, gen);
}

io::PickleValue manifest_object(const Source& src, const std::string& rel, const std::string& where) {
  const Json& files = src.manifest.at("files");
  if (!files.contains(rel))
    throw UserError(where + ": not in the manifest (its files: " + [&] {
      std::string k;
      for (const auto& [f, v] : files.items()) k += (k.empty() ? "" : ", ") + f;
      return k;
    }() + ")");
  io::PickleDict top;
  for (const auto& [entry, tensors] : files.at(rel).items()) {
    io::PickleDict dict;
    for (const auto& [name, spec] : tensors.items())
      dict.items.emplace_back(io::PickleValue{name},
                              io::PickleValue{
                                  manifest_tensor(spec.get<std::string>(), entry + "." + name, where, src.seed)});
    top.items.emplace_back(io::PickleValue{entry}, io::PickleValue{std::move(dict)});
  }
  return io::PickleValue{std::move(top)};
}

LoadedFile& load_file(std::map<std::string, LoadedFile>& cache, const Source& src, const std::string& config_path) {
  const std::string path = src.path_of(config_path);
  auto it = cache.find(path);
  if (it != cache.end()) return it->second;
  LoadedFile f;
  if (!src.manifest_path.empty()) {
    f.object = manifest_object(src, released_relative(config_path), path);
    f.sha256 = "(random weights of the manifest's shapes, seed " + std::to_string(src.seed) + ")";
    return cache.emplace(path, std::move(f)).first->second;
  }
  if (!fs::exists(path)) throw UserError(path + ": no such file (a released checkpoint the config names)");
  f.object = io::read_torch_file(path);
  if (f.object.kind() != io::PickleValue::Kind::dict)
    throw UserError(path + ": holds a " + std::string(f.object.kind_name()) + ", expected a dict of state dicts");
  f.sha256 = sha256_file(path);
  return cache.emplace(path, std::move(f)).first->second;
}

// The state dict `entry` of the released file that the config names at `key`, marked as used; `path` gets the
// file's path (for errors), `loaded` the file (its other entries, its SHA-256).
std::map<std::string, torch::Tensor> released_state(const Config& c, const Source& src,
                                                    std::map<std::string, LoadedFile>& files, const std::string& key,
                                                    const std::string& entry, std::string& path, LoadedFile*& loaded) {
  const std::string config_path = string_at(c, key);
  path = src.path_of(config_path);
  loaded = &load_file(files, src, config_path);
  loaded->used.insert(entry);
  return io::state_dict_of(loaded->object, entry, path);
}

// Every parameter and buffer of a module by name.
std::map<std::string, torch::Tensor> tensors_of(const torch::nn::Module& m) {
  std::map<std::string, torch::Tensor> out;
  for (const auto& p : m.named_parameters(true)) out[p.key()] = p.value();
  for (const auto& b : m.named_buffers(true)) out[b.key()] = b.value();
  return out;
}

// Copy one official module's state dict (entry `entry` of the file) into the ude2 model; returns the tensors and
// values copied and marks the ude2 names it filled.
std::pair<int64_t, int64_t> copy_module(const std::string& path, const io::PickleValue& object,
                                        const std::string& entry, const std::string& module, const std::string& decoder,
                                        std::map<std::string, torch::Tensor>& target, std::set<std::string>& filled) {
  const auto state = io::state_dict_of(object, entry, path);
  int64_t tensors = 0, values = 0;
  torch::NoGradGuard no_grad;
  for (const auto& [key, tensor] : state) {
    const std::string name = tokenizer_tensor_name(module, key, decoder);
    auto it = name.empty() ? target.end() : target.find(name);
    if (it == target.end())
      throw UserError(path + ": " + entry + "." + key + ": no such tensor in the config's " + decoder +
                      " tokenizer (an extra or renamed tensor)");
    if (tensor.sizes() != it->second.sizes())
      throw UserError(path + ": " + entry + "." + key + ": shape " + c10::str(tensor.sizes()) +
                      ", the config's tokenizer expects " + c10::str(it->second.sizes()));
    if (!tensor.is_floating_point())
      throw UserError(path + ": " + entry + "." + key + ": " + std::string(c10::toString(tensor.scalar_type())) +
                      " values, expected floating point");
    it->second.copy_(tensor.to(it->second.scalar_type()));
    filled.insert(name);
    ++tensors;
    values += tensor.numel();
  }
  return {tensors, values};
}

struct Hands {
  torch::Tensor left_mean, left_basis, right_mean, right_basis;  // [45], [45, 12]
};

Hands read_mano(const std::string& path, int64_t components) {
  const auto arrays = io::read_npz(path);
  Hands h;
  auto basis = [&](const char* key) {
    const auto& c = io::require(arrays, key, path);
    if (c.dim() != 2 || c.size(1) != 45 || c.size(0) < components)
      throw UserError(path + ": " + key + ": shape " + c10::str(c.sizes()) +
                      ", expected [>= " + std::to_string(components) + ", 45] (MANO's PCA components, one per row)");
    return c.narrow(0, 0, components).t().to(torch::kFloat).contiguous();
  };
  auto mean = [&](const char* key) {
    const auto& m = io::require(arrays, key, path);
    if (m.numel() != 45) throw UserError(path + ": " + key + ": " + std::to_string(m.numel()) + " values, expected 45");
    return m.reshape({45}).to(torch::kFloat);
  };
  h.left_basis = basis("hands_componentsl");
  h.right_basis = basis("hands_componentsr");
  h.left_mean = mean("hands_meanl");
  h.right_mean = mean("hands_meanr");
  return h;
}

const std::map<std::string, std::string>& domains() {
  static const std::map<std::string, std::string> d = {{"t2m", "text"}, {"a2m", "music"}, {"s2m", "speech"}};
  return d;
}

// The official parts on ude2 skeletons: the torso's 24 axis-angles are SMPL's joints; text and music on SMPL
// (smpl24), speech on SMPL-X (smplx55) with the hands, where SMPL's two hand joints (22, 23) are placeholders, as
// the official renderer drops them when it poses SMPL-X.
PartSpec part_spec(const std::string& task, const std::string& part, const std::string& where, Skeleton& skeleton) {
  if (part == "body") {
    skeleton = smpl24();
    PartSpec torso = default_parts(skeleton).at(0);
    if (task == "s2m") {
      skeleton = smplx55();
      torso.joints.resize(22);
      torso.joints.insert(torso.joints.end(), {"", ""});
    }
    return torso;
  }
  if (part == "left" || part == "right") {
    skeleton = smplx55();
    const auto parts = default_parts(skeleton);
    return parts.at(part == "left" ? 1 : 2);
  }
  throw UserError(where + ": part " + quote(part) + " is not one ude2 imports (expected body, left, right)");
}

ImportedFile import_tokenizer(const Config& c, const Source& src, const std::string& task, const std::string& part,
                              std::map<std::string, LoadedFile>& files, const Hands* hands,
                              tokenizers::TokenizerSet& set) {
  const std::string where = "model.vqvae." + task + "." + part;
  auto options = seqvq_options_of(c, where);
  const std::string config_path = string_at(c, "eval.checkpoints.vqvae." + task + "." + part);
  const std::string path = src.path_of(config_path);
  Skeleton skeleton;
  PartSpec spec = part_spec(task, part, c.path + ": " + where, skeleton);
  const int64_t expected = spec.pca_components > 0 ? spec.pca_components : part_feature_dim(spec);
  if (options.input_dim != expected)
    throw UserError(c.path + ": " + where + ".vqencoder.input_size: " + std::to_string(options.input_dim) +
                    ", expected " + std::to_string(expected) + " for the official " + part + " features");
  auto tok = std::make_unique<tokenizers::Tokenizer>(spec, domains().at(task), skeleton, 30.0, options);
  if (spec.pca_components > 0 && hands)
    tok->set_identity_normalizers(part == "left" ? hands->left_mean : hands->right_mean,
                                  part == "left" ? hands->left_basis : hands->right_basis);
  else tok->set_identity_normalizers();

  LoadedFile& file = load_file(files, src, config_path);
  auto target = tensors_of(*tok->model());
  std::set<std::string> filled;
  ImportedFile report{"tokenizer " + task + "/" + part, path, file.sha256, 0, 0, {}};
  for (const char* module : {"vqencoder", "vqdecoder", "quantizer"}) {
    const std::string entry = part + "_" + module;
    auto [n, v] = copy_module(path, file.object, entry, module, options.seqvq.decoder, target, filled);
    report.tensors += n;
    report.values += v;
    file.used.insert(entry);
  }
  for (const auto& [name, t] : target) {
    if (filled.count(name) || ude2_only(name)) continue;
    std::string module;
    const std::string official = official_tensor_name(name, options.seqvq.decoder, module);
    throw UserError(path + ": " + part + "_" + module + "." + official + ": missing (the config's " +
                    options.seqvq.decoder + " tokenizer has it)");
  }
  tok->model()->eval();
  set.add(std::move(tok));
  return report;
}

std::vector<std::string> keys_of(const Json& j) {
  std::vector<std::string> out;
  if (j.is_object())
    for (const auto& [k, v] : j.items()) out.push_back(k);
  return out;
}

// ---- the generator ------------------------------------------------------------------------------------------

const std::map<std::string, std::string>& parts() {
  static const std::map<std::string, std::string> p = {
      {"body", "torso"}, {"left", "left_hand"}, {"right", "right_hand"}};
  return p;
}

// Equal integers at two keys, or a UserError naming both.
int64_t same(const Config& c, const std::string& a, const std::string& b) {
  const int64_t x = int_at(c, a), y = int_at(c, b);
  if (x != y)
    throw UserError(c.path + ": " + b + ": " + std::to_string(y) + " differs from " + a + " (" + std::to_string(x) +
                    "); ude2's generator has one width and one head count for these");
  return x;
}

generator::GeneratorOptions generator_options_of(const Config& c) {
  const std::string u = "model.ude", enc = u + ".encoder", base = u + ".gpt.gpt_base";
  allow_only(c, u,
             {"arch_name", "arch_path", "d_embed", "trainable", "pretrained", "encoder", "decoder", "gpt",
              "print_model"});
  expect_name(c, u + ".arch_name", {"UDEModel"});
  expect_name(c, enc + ".arch_name", {"EncoderModel"});
  expect_name(c, u + ".gpt.arch_name", {"CrossCondGPT"});
  expect_name(c, base + ".arch_name", {"CrossCondGPTBase"});
  allow_only(c, enc,
             {"arch_path", "arch_name", "max_seq_length", "d_audio", "d_text", "d_speech", "d_word", "n_emo", "n_ids",
              "d_model", "d_inner", "n_head", "n_layers", "dropout"});
  allow_only(c, base,
             {"arch_name", "arch_path", "d_ids_model", "d_cond_model", "d_latent", "n_tokens", "n_positions", "drop",
              "block_size", "attn_pdrop", "resid_pdrop", "n_layers", "n_head"});
  if (at(c, u).contains("trainable") && !at(c, u + ".trainable").empty())
    throw UserError(c.path + ": " + u + ".trainable: " + at(c, u + ".trainable").dump() +
                    "; pretrained encoders trained with the model are not imported (expected [])");
  generator::GeneratorOptions o;
  const int64_t d = int_at(c, base + ".d_latent");
  same(c, base + ".d_latent", base + ".d_cond_model");
  same(c, base + ".d_latent", enc + ".d_model");
  same(c, base + ".d_latent", u + ".decoder.d_model");
  same(c, base + ".d_latent", u + ".decoder.d_latent");
  o.transformer.d_model = d;
  o.transformer.heads = same(c, base + ".n_head", enc + ".n_head");
  o.transformer.ff_dim = 4 * d;  // the GPT blocks' MLP
  o.transformer.norm_first = true;
  const Json& drop = at(c, base + ".drop");
  o.transformer.dropout = drop.is_number() ? drop.get<double>() : 0.1;
  o.encoder.architecture = "official";
  o.encoder.layers = int_at(c, enc + ".n_layers", 0, 64);
  o.encoder.max_length = int_at(c, enc + ".max_seq_length", 2);
  o.encoder.fixed_length = true;
  o.encoder.mask_padding = true;
  o.encoder.domains = {"text", "music", "speech"};
  o.encoder.num_speakers = int_at(c, enc + ".n_ids", 0);
  o.encoder.official.d_text = int_at(c, enc + ".d_text");
  o.encoder.official.d_audio = int_at(c, enc + ".d_audio");
  o.encoder.official.d_speech = int_at(c, enc + ".d_speech");
  o.encoder.official.num_emotions = int_at(c, enc + ".n_emo", 0);
  o.encoder.official.ff_dim = int_at(c, enc + ".d_inner");
  o.decoder.architecture = "official_gpt";
  o.decoder.base_layers = int_at(c, base + ".n_layers", 0, 64);
  o.decoder.max_tokens = int_at(c, base + ".n_positions", 2);
  o.decoder.part_streams = "own";
  o.semantic.source = "aggregation";
  const int64_t code = same(c, u + ".d_embed", base + ".d_ids_model");
  o.heads.clear();
  int64_t head_layers = -1;
  for (const auto& task : keys_of(at(c, u + ".gpt.gpt_head"))) {
    if (!domains().count(task))
      throw UserError(c.path + ": " + u + ".gpt.gpt_head." + task + ": unknown task (expected t2m, a2m, s2m)");
    for (const auto& part : keys_of(at(c, u + ".gpt.gpt_head." + task))) {
      const std::string h = u + ".gpt.gpt_head." + task + "." + part;
      allow_only(c, h,
                 {"arch_path", "arch_name", "d_model", "d_latent", "n_tokens", "n_positions", "drop", "block_size",
                  "attn_pdrop", "resid_pdrop", "n_layers", "n_head"});
      expect_name(c, h + ".arch_name", {"CrossCondGPTHead"});
      if (!parts().count(part)) throw UserError(c.path + ": " + h + ": unknown part (expected body, left, right)");
      same(c, base + ".d_latent", h + ".d_latent");
      same(c, base + ".n_head", h + ".n_head");
      const int64_t layers = int_at(c, h + ".n_layers", 0, 64);
      if (head_layers >= 0 && layers != head_layers)
        throw UserError(c.path + ": " + h + ".n_layers: " + std::to_string(layers) + ", another head has " +
                        std::to_string(head_layers) + "; ude2's heads have one depth");
      head_layers = layers;
      generator::HeadOptions head;
      head.part = parts().at(part);
      head.domain = domains().at(task);
      head.codebook_size = int_at(c, "model.vqvae." + task + "." + part + ".quantizer.n_e", 2);
      head.code_dim = int_at(c, "model.vqvae." + task + "." + part + ".quantizer.e_dim");
      if (head.code_dim != code)
        throw UserError(c.path + ": model.vqvae." + task + "." + part +
                        ".quantizer.e_dim: " + std::to_string(head.code_dim) + ", expected " + u + ".d_embed (" +
                        std::to_string(code) + "): the GPT reads code vectors through one ids_emb");
      const int64_t rows = int_at(c, h + ".n_tokens", 4);
      if (rows < head.codebook_size + 3)
        throw UserError(c.path + ": " + h + ".n_tokens: " + std::to_string(rows) + " cannot hold the " +
                        std::to_string(head.codebook_size) + " codes and 3 special tokens of its tokenizer");
      o.heads.push_back(head);
    }
  }
  o.decoder.head_layers = std::max<int64_t>(head_layers, 0);
  generator::check(o);
  return o;
}

// Official sub-names of one GPT block -> ude2's DecoderLayer names.
std::string block_name(const std::string& rest) {
  static const std::vector<std::pair<std::string, std::string>> map = {{"ln1.", "norm1."},
                                                                       {"ln2.", "norm3."},
                                                                       {"attn.key.", "self_attention.k."},
                                                                       {"attn.query.", "self_attention.q."},
                                                                       {"attn.value.", "self_attention.v."},
                                                                       {"attn.proj.", "self_attention.o."},
                                                                       {"mlp.0.", "ff.expand."},
                                                                       {"mlp.2.", "ff.project."}};
  for (const auto& [from, to] : map)
    if (starts_with(rest, from)) return to + rest.substr(from.size());
  return "";
}

struct GeneratorImport {
  std::string path;
  std::map<std::string, torch::Tensor> target;  // the ude2 generator's tensors by name
  std::set<std::string> filled;
  std::vector<std::string> not_imported;
  int64_t tensors = 0, values = 0;

  void assign(const std::string& name, const torch::Tensor& value, const std::string& key) {
    auto it = target.find(name);
    if (it == target.end())
      throw UserError(path + ": model." + key +
                      ": no such tensor in the config's generator (an extra or renamed tensor)");
    if (value.sizes() != it->second.sizes())
      throw UserError(path + ": model." + key + ": shape " + c10::str(value.sizes()) +
                      ", the config's generator expects " + c10::str(it->second.sizes()) + " (" + name + ")");
    torch::NoGradGuard no_grad;
    it->second.copy_(value.to(it->second.scalar_type()));
    filled.insert(name);
  }
};

// One head's rows: ude2 orders a head's vocabulary codes first, then SOS, EOS, PAD; the official code specials
// first, then codes. Rows past K + 3 name no code of this head.
torch::Tensor head_rows(const torch::Tensor& w, int64_t k, const std::string& key, GeneratorImport& g) {
  if (w.dim() != 2 || w.size(0) < k + 3)
    throw UserError(g.path + ": model." + key + ": shape " + c10::str(w.sizes()) + ", expected at least " +
                    std::to_string(k + 3) + " rows");
  if (w.size(0) > k + 3)
    g.not_imported.push_back("model." + key + " rows " + std::to_string(k + 3) + ".." + std::to_string(w.size(0) - 1) +
                             " (past the head's " + std::to_string(k) + " codes and 3 specials)");
  return torch::cat({w.narrow(0, 3, k), w.narrow(0, 0, 3)}, 0);
}

void map_generator_tensor(const std::string& key, const torch::Tensor& t, const generator::GeneratorOptions& o,
                          GeneratorImport& g) {
  auto heads_with = [&](const std::function<void(const std::string& prefix)>& f) {
    for (const auto& h : o.heads) f("decoder.head_" + h.part + "_" + h.domain + ".");
  };
  static const std::set<std::string> unused = {"encoder.m_proj.weight", "encoder.w_proj.weight", "encoder.m_token",
                                               "encoder.w_token"};
  if (unused.count(key) || starts_with(key, "style.")) {
    g.not_imported.push_back("model." + key + " (not used by the official forward)");
    return;
  }
  if (key == "special_token_embedding.weight")
    return heads_with([&](const std::string& p) { g.assign(p + "embedding.specials", t, key); });
  if (starts_with(key, "style_proj.")) return g.assign("encoder." + key, t, key);
  if (key == "decoder.base.pos_emb") return g.assign("decoder.positions", t.reshape({t.size(-2), t.size(-1)}), key);
  if (starts_with(key, "decoder.base.ids_emb."))
    return heads_with([&](const std::string& p) { g.assign(p + "embedding.project." + key.substr(21), t, key); });
  if (starts_with(key, "decoder.base.cond_emb.")) return g.assign("decoder.cond_emb." + key.substr(22), t, key);
  static const std::regex base_block("^decoder\\.base\\.blocks\\.([0-9]+)\\.(.*)$");
  static const std::regex head_block("^decoder\\.heads\\.([a-z0-9]+)_([a-z]+)\\.(.*)$");
  static const std::regex enc_layer("^encoder\\.transformer\\.layers\\.([0-9]+)\\.(.*)$");
  std::smatch m;
  auto block = [&](const std::string& prefix, const std::string& rest) {
    if (rest == "attn.mask") {
      g.not_imported.push_back("model." + key + " (the causal mask; ude2 builds its own)");
      return;
    }
    const std::string name = block_name(rest);
    if (name.empty()) throw UserError(g.path + ": model." + key + ": no such tensor in the config's generator");
    g.assign(prefix + name, t, key);
  };
  if (std::regex_match(key, m, base_block)) return block("decoder.base." + m[1].str() + ".", m[2].str());
  if (std::regex_match(key, m, head_block)) {
    const std::string task = m[1].str(), part = m[2].str(), rest = m[3].str();
    if (!domains().count(task) || !parts().count(part))
      throw UserError(g.path + ": model." + key + ": a head the config does not have");
    const std::string prefix = "decoder.head_" + parts().at(part) + "_" + domains().at(task) + ".";
    static const std::regex head_layer("^blocks\\.([0-9]+)\\.(.*)$");
    std::smatch hm;
    if (std::regex_match(rest, hm, head_layer)) return block(prefix + "layers." + hm[1].str() + ".", hm[2].str());
    if (starts_with(rest, "ln_f.")) return g.assign(prefix + "final_norm." + rest.substr(5), t, key);
    if (rest == "head.weight") {
      int64_t k = 0;
      for (const auto& h : o.heads)
        if (h.part == parts().at(part) && h.domain == domains().at(task)) k = h.codebook_size;
      return g.assign(prefix + "output.weight", head_rows(t, k, key, g), key);
    }
    throw UserError(g.path + ": model." + key + ": no such tensor in the config's generator");
  }
  if (std::regex_match(key, m, enc_layer)) {
    const std::string prefix = "encoder.layers." + m[1].str() + ".", rest = m[2].str();
    if (rest == "self_attn.in_proj_weight" || rest == "self_attn.in_proj_bias") {
      const std::string what = rest == "self_attn.in_proj_weight" ? "weight" : "bias";
      const int64_t dm = o.transformer.d_model;
      if (t.size(0) != 3 * dm)
        throw UserError(g.path + ": model." + key + ": shape " + c10::str(t.sizes()) + ", expected " +
                        std::to_string(3 * dm) + " rows (query, key, value)");
      const char* qkv[] = {"q", "k", "v"};
      for (int i = 0; i < 3; ++i) g.assign(prefix + "attention." + qkv[i] + "." + what, t.narrow(0, i * dm, dm), key);
      return;
    }
    static const std::vector<std::pair<std::string, std::string>> map = {{"self_attn.out_proj.", "attention.o."},
                                                                         {"linear1.", "ff.expand."},
                                                                         {"linear2.", "ff.project."},
                                                                         {"norm1.", "norm1."},
                                                                         {"norm2.", "norm2."}};
    for (const auto& [from, to] : map)
      if (starts_with(rest, from)) return g.assign(prefix + to + rest.substr(from.size()), t, key);
    throw UserError(g.path + ": model." + key + ": no such tensor in the config's generator");
  }
  if (starts_with(key, "encoder.")) return g.assign(key, t, key);  // the official encoder's own names
  throw UserError(g.path + ": model." + key +
                  ": no such tensor in the config's generator (an extra or renamed tensor)");
}

ImportedFile import_generator(const Config& c, const Source& src, std::map<std::string, LoadedFile>& files,
                              tokenizers::TokenizerSet& tokenizers, const std::string& dir,
                              std::vector<std::string>& not_imported) {
  const auto options = generator_options_of(c);
  std::string path;
  LoadedFile* file = nullptr;
  const auto state = released_state(c, src, files, "eval.checkpoints.ude", "model", path, file);
  generator::Generator gen(options);
  GeneratorImport g;
  g.path = path;
  g.target = tensors_of(*gen);
  for (const auto& [key, t] : state) {
    if (!t.is_floating_point())
      throw UserError(path + ": model." + key + ": " + std::string(c10::toString(t.scalar_type())) +
                      " values, expected floating point");
    map_generator_tensor(key, t, options, g);
    ++g.tensors;
    g.values += t.numel();
  }
  for (const auto& h : options.heads) {
    auto& tok = tokenizers.at(h.part, h.domain);
    gen->set_codebook(h.part, h.domain, tok.model()->quantizer()->codebook().detach());
    g.filled.insert("decoder.head_" + h.part + "_" + h.domain + ".embedding.codebook");
  }
  for (const auto& [name, t] : g.target)
    if (!g.filled.count(name))
      throw UserError(path + ": model: no tensor for the generator's " + name + " (a missing tensor)");
  gen->eval();
  fs::make_directories(dir);
  Json j;
  j["format"] = 1;
  j["generator"] = config::to_json(options);
  fs::write_file_atomic(fs::join(dir, "generator.json"), j.dump(2) + "\n");
  save_module(*gen, fs::join(dir, "model.pt"));
  not_imported.insert(not_imported.end(), g.not_imported.begin(), g.not_imported.end());
  return ImportedFile{"generator", path, file->sha256, g.tensors, g.values, {}};
}

// ---- the motion prior ---------------------------------------------------------------------------------------

// model.perception.all (the official MotionEncoderV1) as ude2's motion VAE, architecture "official".
evaluators::MotionAeOptions prior_options_of(const Config& c) {
  const std::string w = "model.perception.all";
  allow_only(c, w,
             {"arch_path", "arch_name", "d_input", "d_model", "d_inner", "n_head", "n_layer", "dropout", "activation"});
  expect_name(c, w + ".arch_name", {"MotionEncoderV1"});
  if (at(c, w).contains("activation") && string_at(c, w + ".activation") != "gelu")
    throw UserError(c.path + ": " + w + ".activation: " + quote(string_at(c, w + ".activation")) +
                    ", expected gelu (the released prior's)");
  if (int_at(c, w + ".d_input") != 75)
    throw UserError(c.path + ": " + w + ".d_input: " + std::to_string(int_at(c, w + ".d_input")) +
                    ", expected 75 (the official body vector: root translation and SMPL's 24 axis-angles)");
  evaluators::MotionAeOptions o;
  o.architecture = "official";
  o.d_model = int_at(c, w + ".d_model");
  o.ff_dim = int_at(c, w + ".d_inner");
  o.heads = int_at(c, w + ".n_head");
  o.layers = int_at(c, w + ".n_layer");
  if (o.d_model % o.heads != 0)
    throw UserError(c.path + ": " + w + ".n_head: " + std::to_string(o.heads) + " does not divide d_model " +
                    std::to_string(o.d_model));
  o.hands = false;
  o.max_frames = 998;  // the official positional table's 1000 rows, less the mu and sigma tokens
  o.min_frames = 1;
  return o;
}

// The ude2 name of one tensor of the prior's state dict ("" for none).
std::string prior_tensor_name(const std::string& key) {
  if (key == "position_enc.positional_encoding") return "encoder.sinusoid";
  if (starts_with(key, "linear.")) return "encoder.input." + key.substr(7);
  if (starts_with(key, "encoder.layers.")) return "encoder.layers." + key.substr(15);
  return "";
}

// train.checkpoints.perception.all (its entry "encoder") as DIR/prior: an evaluator run of kind motion_ae that
// MotionPrior::load reads (model.motion_prior of a training config).
ImportedFile import_prior(const Config& c, const Source& src, std::map<std::string, LoadedFile>& files,
                          const std::string& dir, std::vector<std::string>& not_imported) {
  const auto o = prior_options_of(c);
  std::string path;
  LoadedFile* file = nullptr;
  const auto state = released_state(c, src, files, "train.checkpoints.perception.all", "encoder", path, file);
  if (file->object.find("decoder")) {
    file->used.insert("decoder");
    not_imported.push_back(path + ": decoder (the prior's VAE decoder: the semantic term reads its encoder only)");
  }
  evaluators::MotionVae vae(75, o);
  auto target = tensors_of(*vae);
  std::set<std::string> filled = {"feature_mean", "feature_std"};  // identity: the official features are raw
  ImportedFile report{"motion prior (perception/all)", path, file->sha256, 0, 0, {}};
  torch::NoGradGuard no_grad;
  for (const auto& [key, t] : state) {
    if (!t.is_floating_point())
      throw UserError(path + ": encoder." + key + ": " + std::string(c10::toString(t.scalar_type())) +
                      " values, expected floating point");
    const bool token = key == "mu" || key == "sigma";
    const std::string name = token ? "encoder.tokens" : prior_tensor_name(key);
    auto it = name.empty() ? target.end() : target.find(name);
    if (it == target.end())
      throw UserError(path + ": encoder." + key +
                      ": no such tensor in the config's motion prior (an extra or "
                      "renamed tensor)");
    auto dest = token ? it->second[key == "mu" ? 0 : 1] : it->second;
    if (t.sizes() != dest.sizes())
      throw UserError(path + ": encoder." + key + ": shape " + c10::str(t.sizes()) +
                      ", the config's motion prior expects " + c10::str(dest.sizes()));
    dest.copy_(t.to(dest.scalar_type()));
    filled.insert(token ? name + "." + key : name);
    ++report.tensors;
    report.values += t.numel();
  }
  for (const auto& [name, t] : target) {
    const bool done = name == "encoder.tokens" ? filled.count(name + ".mu") && filled.count(name + ".sigma")
                                               : filled.count(name) > 0;
    if (!done)
      throw UserError(path + ": encoder: no tensor for the prior's " + name +
                      " (a missing tensor: mu, sigma, linear, "
                      "position_enc and encoder.layers are expected)");
  }
  vae->eval();
  evaluators::EvaluatorMeta meta;
  meta.kind = "motion_ae";
  meta.feature_dim = 75;
  meta.fps = 30.0;
  meta.ae = o;
  CheckpointState st;
  st.kind = "motion_ae";
  st.reason = "import-official";
  CheckpointStore store(dir);
  store.save(st, Json{{"model", config::to_json(o)}}, [&](const std::string& ckpt) {
    evaluators::write_evaluator_meta(ckpt, meta);
    save_module(*vae, fs::join(ckpt, "model.pt"));
  });
  return report;
}

// The generator run: a UnifiedModel of the official generator with the user's TorchScript encoders (adapter none),
// its tokenizers hard-linked from DIR/tokenizers. "" when an encoder file is missing (the reason in `why`).
std::string write_generator_run(const ImportOptions& options, const std::string& dir, int64_t prior_dim,
                                std::string& why) {
  auto gen = load_imported_generator(fs::join(dir, "generator"));
  generator::UnifiedOptions u;
  u.generator = gen->options();
  u.encoders.adapter.kind = "none";
  u.encoders.adapter.d = u.generator.transformer.d_model;
  const auto& official = u.generator.encoder.official;
  std::vector<std::string> missing;
  for (const auto& domain : generator::head_domains(u.generator)) {
    if (domain == "text") {
      if (options.text_encoder.empty()) missing.push_back("--text-encoder");
      u.encoders.text.kind = "clip_torchscript";
      u.encoders.text.path = options.text_encoder;
      u.encoders.text.output_dim = official.d_text;
      u.encoders.text.frozen = true;
      u.encoders.text.caption = "first";
    } else {
      const bool music = domain == "music";
      auto& a = music ? u.encoders.music : u.encoders.speech;
      a.kind = "torchscript";
      a.path = music ? options.music_encoder : options.speech_encoder;
      if (a.path.empty()) missing.push_back(music ? "--music-encoder" : "--speech-encoder");
      a.output_dim = music ? official.d_audio : official.d_speech;
      a.frame_rate = music ? options.music_frame_rate : options.speech_frame_rate;
      a.frozen = true;
    }
  }
  if (!missing.empty()) {
    std::string list;
    for (const auto& m : missing) list += (list.empty() ? "" : ", ") + m;
    why = "no generator run: give the pretrained encoders as TorchScript files (" + list +
          "; scripts/export_encoders.py writes them)";
    return "";
  }
  generator::UnifiedModel model(u);
  const auto moved = generator::transfer_by_name(*gen, *model->generator);
  if (!moved.fresh.empty() || !moved.mismatched.empty())
    throw std::logic_error("import-official: the generator run does not hold the imported generator");
  model->eval();
  CheckpointState state;
  state.kind = "generator";
  state.reason = "import-official";
  // Sampling as demo.py runs by default: SaS with the cosine kernel at t 2 over all codes (its top-k 10 is never
  // applied), on the official schedule. ude2-generate's flags override it (--sampling greedy, --schedule windows).
  Json sample = {{"kind", "semantic_aware"}, {"sas_kernel", "cosine"}, {"sas_temperature", 2.0}, {"top_k", 0},
                 {"schedule", "official"},   {"window_frames", 160}};
  Json config = {{"model", config::to_json(u)}, {"sample", sample}};
  // A run config that continues from the import (ude2-train --config DIR/finetune.json; --print-config shows every
  // option of the imported model): the data section is an example, BEAT under data/beat, for the user to edit.
  Json finetune = config;
  finetune["run"] = {{"name", "official_finetune"}, {"out_dir", "runs/official_finetune"}};
  finetune["model"]["init_from"] = options.out;
  for (const auto& h : u.generator.heads)
    finetune["model"]["tokenizers"][h.part + "/" + h.domain] =
        fs::join(fs::join(options.out, "tokenizers"), h.part + "_" + h.domain);
  if (fs::exists(fs::join(dir, "prior"))) {  // the semantic term with the released prior, as the official training
    finetune["model"]["motion_prior"] = fs::join(options.out, "prior");
    finetune["model"]["generator"]["semantic"]["motion_dim"] = prior_dim;
  }
  finetune["data"] = {{"datasets", Json::array({{{"kind", "beat"}, {"root", "data/beat"}, {"fps", 30}}})},
                      {"domains", Json::array({{{"domain", "speech"}, {"weight", 1.0}}})}};
  fs::write_file_atomic(fs::join(dir, "finetune.json"), finetune.dump(2) + "\n");
  CheckpointStore store(dir);
  return store.save(state, config, [&](const std::string& ckpt) {
    save_module(*model, fs::join(ckpt, "model.pt"));
    const std::string from = fs::join(dir, "tokenizers"), to = fs::join(ckpt, "tokenizers");
    for (const auto& e : std::filesystem::recursive_directory_iterator(from)) {
      const auto target = std::filesystem::path(to) / std::filesystem::relative(e.path(), from);
      if (e.is_directory()) std::filesystem::create_directories(target);
      else {
        std::filesystem::create_directories(target.parent_path());
        std::error_code ec;
        std::filesystem::create_hard_link(e.path(), target, ec);
        if (ec) std::filesystem::copy_file(e.path(), target);  // another file system: a copy
      }
    }
  });
}

}  // namespace

ImportReport import_official(const ImportOptions& options) {
  Source src;
  src.from = options.from;
  src.seed = options.seed;
  if (!options.manifest.empty()) {
    src.manifest_path = options.manifest;
    src.manifest = config::parse_json(fs::read_file(options.manifest), options.manifest);
    if (!src.manifest.is_object() || !src.manifest.contains("files") || !src.manifest["files"].is_object())
      throw UserError(options.manifest + ": files: missing; expected {\"files\": {released path: {entry: {tensor: "
                                         "\"float32[shape]\"}}}}");
  } else if (options.from.empty() || !fs::is_directory(options.from)) {
    throw UserError(options.from + ": not a directory (--from: the released pretrained_models folder)");
  }
  if (fs::exists(options.out))
    throw UserError(options.out + ": exists; import-official writes a new directory (--out)");
  Config c{io::read_yaml_file(options.config), options.config};
  if (!c.root.is_object()) throw UserError(options.config + ": expected a mapping at the top level");
  std::unique_ptr<Hands> hands;
  if (!options.smplx_model.empty()) hands = std::make_unique<Hands>(read_mano(options.smplx_model, 12));

  ImportReport report;
  report.out = options.out;
  report.hands_as_rotations = hands != nullptr;
  std::map<std::string, LoadedFile> files;
  tokenizers::TokenizerSet set;
  for (const auto& task : keys_of(at(c, "model.vqvae"))) {
    if (!domains().count(task))
      throw UserError(options.config + ": model.vqvae." + task + ": unknown task (expected t2m, a2m, s2m)");
    for (const auto& part : keys_of(at(c, "model.vqvae." + task)))
      report.files.push_back(import_tokenizer(c, src, task, part, files, hands.get(), set));
  }
  fs::write_directory_atomic(options.out, [&](const std::string& partial) {
    if (at(c, "model").contains("ude"))
      report.files.push_back(import_generator(c, src, files, set, fs::join(partial, "generator"), report.not_imported));
    int64_t prior_dim = 0;
    if (at(c, "model").contains("perception")) {
      report.files.push_back(import_prior(c, src, files, fs::join(partial, "prior"), report.not_imported));
      prior_dim = prior_options_of(c).d_model;
      report.prior = fs::join(options.out, "prior");
    }
    for (auto& f : report.files) {
      const auto& loaded = files.at(f.path);
      for (const auto& k : loaded.object.keys())
        if (!loaded.used.count(k)) f.left_out.push_back(k);
    }
    set.save(fs::join(partial, "tokenizers"));
    if (fs::exists(fs::join(partial, "generator"))) {
      const std::string ckpt = write_generator_run(options, partial, prior_dim, report.no_checkpoint_reason);
      if (!ckpt.empty()) report.checkpoint = fs::join(options.out, std::filesystem::relative(ckpt, partial).string());
    }
    Json j;
    j["format"] = 1;
    j["from"] = options.manifest.empty() ? options.from : "manifest " + options.manifest;
    j["config"] = options.config;
    j["hands"] = hands ? "rotations (MANO PCA from " + options.smplx_model + ")" : "MANO PCA coefficients";
    j["files"] = Json::array();
    for (const auto& f : report.files)
      j["files"].push_back({{"what", f.what},
                            {"path", f.path},
                            {"sha256", f.sha256},
                            {"tensors", f.tensors},
                            {"values", f.values},
                            {"not_weights", f.left_out}});
    j["not_imported"] = report.not_imported;
    fs::write_file_atomic(fs::join(partial, "import.json"), j.dump(2) + "\n");
  });
  return report;
}

generator::Generator load_imported_generator(const std::string& dir) {
  const std::string index = fs::join(dir, "generator.json");
  if (!fs::exists(index)) throw UserError(index + ": no such file (expected a generator import-official wrote)");
  const Json j = config::parse_json(fs::read_file(index), index);
  if (!j.is_object() || !j.contains("generator")) throw UserError(index + ": generator: missing");
  config::Document doc;
  doc.json = j["generator"];
  doc.sources.root = index;
  const auto o = config::parse<generator::GeneratorOptions>(doc);
  generator::Generator gen(o);
  load_module(*gen, fs::join(dir, "model.pt"));
  gen->eval();
  return gen;
}

}  // namespace ude2::official
