#include "tokenizers/tokenizer.h"

#include <filesystem>
#include <mutex>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/config.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "motion/rotations.h"

namespace ude2::tokenizers {

namespace {
constexpr int kTokenizerFormat = 1;

Json tensor_rows(const torch::Tensor& t) {
  auto c = t.to(torch::kDouble).contiguous();
  Json rows = Json::array();
  for (int64_t i = 0; i < c.size(0); ++i) {
    Json row = Json::array();
    for (int64_t j = 0; j < c.size(1); ++j) row.push_back(c[i][j].item<double>());
    rows.push_back(row);
  }
  return rows;
}

Json read_json(const std::string& path) { return config::parse_json(fs::read_file(path), path); }

// Copy the files of a tokenizer directory (not recursive: checkpoints keep only files).
void copy_tokenizer_files(const std::string& from, const std::string& to) {
  fs::make_directories(to);
  for (const auto* name : {"model.pt", "tokenizer.json", "normalizer_local.pt", "normalizer_global.pt"}) {
    const std::string src = fs::join(from, name);
    if (!fs::exists(src)) throw UserError(src + ": no such file (expected a tokenizer directory)");
    fs::write_file_atomic(fs::join(to, name), fs::read_file(src));
  }
}
}  // namespace

Json skeleton_to_json(const Skeleton& s) {
  Json j;
  j["name"] = s.name;
  j["joints"] = s.joints;
  j["parents"] = s.parents;
  j["offsets"] = tensor_rows(s.offsets);
  j["metres_per_unit"] = s.metres_per_unit;
  std::vector<int> end_sites;
  for (bool e : s.end_sites) end_sites.push_back(e ? 1 : 0);
  j["end_sites"] = end_sites;
  return j;
}

Skeleton skeleton_from_json(const Json& j, const std::string& where) {
  Skeleton s;
  try {
    s.name = j.at("name").get<std::string>();
    s.joints = j.at("joints").get<std::vector<std::string>>();
    s.parents = j.at("parents").get<std::vector<int64_t>>();
    const auto rows = j.at("offsets").get<std::vector<std::vector<double>>>();
    std::vector<float> flat;
    for (const auto& r : rows) {
      if (r.size() != 3) throw UserError(where + ": skeleton.offsets: rows of 3 values expected");
      flat.insert(flat.end(), r.begin(), r.end());
    }
    s.offsets = torch::tensor(flat, torch::kFloat).view({static_cast<int64_t>(rows.size()), 3});
    s.metres_per_unit = j.at("metres_per_unit").get<double>();
    for (int e : j.value("end_sites", std::vector<int>{})) s.end_sites.push_back(e != 0);
  } catch (const Json::exception& e) {
    throw UserError(where + ": skeleton: " + e.what());
  }
  s.validate();
  return s;
}

Tokenizer::Tokenizer(PartSpec part, std::string domain, Skeleton skeleton, double fps, VqVaeOptions options)
    : part_(std::move(part)), domain_(std::move(domain)), skeleton_(std::move(skeleton)), fps_(fps),
      options_(std::move(options)) {
  // Only a part with a root has two representations; the two-stage decoder needs one.
  if (!part_.root) options_.two_stage = false;
  local_ = PartNormalizer(part_, options_.two_stage ? RootMode::offsets : RootMode::global);
  global_ = PartNormalizer(part_, RootMode::global);
  options_.input_dim = local_.dim();
  model_ = VqVae(options_);
  if (part_.root && options_.canonical_facing) {
    for (size_t i = 0; i < part_.joints.size(); ++i) {
      const int64_t j = skeleton_.index_of(part_.joints[i]);
      if (j >= 0 && skeleton_.parents.at(static_cast<size_t>(j)) < 0) root_column_ = 3 + 3 * static_cast<int64_t>(i);
    }
  }
}

namespace {
// R_y(yaw) [..., 3, 3]: turns +z to (sin yaw, 0, cos yaw).
torch::Tensor yaw_matrix(const torch::Tensor& yaw) {
  const auto c = torch::cos(yaw), s = torch::sin(yaw), zero = torch::zeros_like(yaw), one = torch::ones_like(yaw);
  auto shape = yaw.sizes().vec();
  shape.insert(shape.end(), {3, 3});
  return torch::stack({c, zero, s, zero, one, zero, -s, zero, c}, -1).reshape(shape);
}

// Turn translation [..., T, 3] and root axis-angles [..., T, 3] by R_y(yaw) (yaw [...]).
void turn(torch::Tensor& trans, torch::Tensor& root, const torch::Tensor& yaw) {
  const auto r = yaw_matrix(yaw).unsqueeze(-3);  // [..., 1, 3, 3]
  trans = matvec3(r, trans);
  root = matrix_to_axis_angle(matmul3(r, axis_angle_to_matrix(root)));
}
}  // namespace

torch::Tensor Tokenizer::canonical(const torch::Tensor& raw, torch::Tensor& anchor) const {
  const int64_t d = raw.size(-1);
  auto trans = raw.narrow(-1, 0, 3);
  auto first = trans.select(-2, 0);
  auto shape = first.sizes().vec();
  shape.back() = 1;
  auto yaw = torch::zeros(shape, raw.options());
  auto relative = trans - first.unsqueeze(-2);
  auto rot = raw.narrow(-1, 3, d - 3);
  if (root_column_ >= 0) {
    // The facing of the first frame: its root orientation applied to +z, projected on the ground.
    const auto r0 = axis_angle_to_matrix(raw.select(-2, 0).narrow(-1, root_column_, 3).to(torch::kDouble));
    const auto facing = r0.select(-1, 2);  // [..., 3]
    yaw = torch::atan2(facing.narrow(-1, 0, 1), facing.narrow(-1, 2, 1)).to(raw.scalar_type());
    auto root = rot.narrow(-1, root_column_ - 3, 3);
    turn(relative, root, -yaw.squeeze(-1));
    rot =
        torch::cat({rot.narrow(-1, 0, root_column_ - 3), root, rot.narrow(-1, root_column_, d - 3 - root_column_)}, -1);
  }
  anchor = torch::cat({first, yaw}, -1);
  return torch::cat({relative, rot}, -1);
}

torch::Tensor Tokenizer::raw_input(const MotionClip& clip) const {
  return part_features(clip, part_, RootMode::global);
}

PartWindow Tokenizer::features(const torch::Tensor& raw) const {
  const int64_t d = part_feature_dim(part_);
  if (raw.dim() < 2 || raw.size(-1) != d)
    throw UserError("tokenizer " + part_.name + "/" + domain_ + ": features of shape " + c10::str(raw.sizes()) +
                    ", expected [..., frames, " + std::to_string(d) + "]");
  PartWindow w;
  const int64_t t = raw.size(-2);
  auto x = raw.to(torch::kFloat);
  if (!part_.root || t == 0) {
    w.local = local_.normalize(x);
    w.global = w.local;
    auto shape = x.sizes().vec();  // [..., T, D] -> [..., 4]: one (zero) anchor per window, as for a root part
    shape.pop_back();
    shape.back() = 4;
    w.anchor = torch::zeros(shape);
    return w;
  }
  const auto global_raw = canonical(x, w.anchor);
  w.global = global_.normalize(global_raw);
  if (local_.mode() == RootMode::offsets) {
    const auto trans = global_raw.narrow(-1, 0, 3);
    auto off = torch::zeros_like(trans);
    if (t > 1) off.narrow(-2, 1, t - 1).copy_(trans.narrow(-2, 1, t - 1) - trans.narrow(-2, 0, t - 1));
    w.local = local_.normalize(torch::cat({off, global_raw.narrow(-1, 3, d - 3)}, -1));
  } else {
    w.local = w.global;
  }
  return w;
}

void Tokenizer::fit_normalizers(const std::vector<torch::Tensor>& raw_windows) {
  if (raw_windows.empty()) throw UserError("tokenizer " + part_.name + "/" + domain_ + ": no training windows");
  std::vector<torch::Tensor> local, global;
  const int64_t d = part_feature_dim(part_);
  for (const auto& w : raw_windows) {
    auto x = w.to(torch::kFloat);
    if (!part_.root) {
      local.push_back(x);
      continue;
    }
    const int64_t t = x.size(0);
    torch::Tensor anchor;
    global.push_back(canonical(x, anchor));
    const auto trans = global.back().narrow(1, 0, 3);
    auto off = torch::zeros_like(trans);
    if (t > 1) off.narrow(0, 1, t - 1).copy_(trans.narrow(0, 1, t - 1) - trans.narrow(0, 0, t - 1));
    local.push_back(local_.mode() == RootMode::offsets ? torch::cat({off, global.back().narrow(1, 3, d - 3)}, 1)
                                                       : global.back());
  }
  local_.fit(local);
  global_.fit(part_.root ? global : local);
  if (options_.two_stage) {
    RootStats rs;
    rs.offsets_mean = local_.mean().narrow(0, 0, 3);
    rs.offsets_std = local_.stddev().narrow(0, 0, 3);
    rs.global_mean = global_.mean().narrow(0, 0, 3);
    rs.global_std = global_.stddev().narrow(0, 0, 3);
    model_->set_root_stats(rs);
  }
}

torch::Tensor Tokenizer::raw_output(const torch::Tensor& output, const torch::Tensor& anchor) const {
  auto raw = global_.denormalize(output);
  if (part_.root) {
    const auto a = anchor.reshape({-1}).to(raw.dtype());
    if (a.numel() != 3 && a.numel() != 4)
      throw UserError("tokenizer " + part_.name + "/" + domain_ +
                      ": an anchor has 3 values (position) or 4 (position, "
                      "yaw), got " +
                      std::to_string(a.numel()));
    raw = raw.clone();
    if (root_column_ >= 0 && a.numel() == 4) {
      auto trans = raw.narrow(-1, 0, 3), root = raw.narrow(-1, root_column_, 3);  // views into raw
      const auto yaw = a.narrow(0, 3, 1).squeeze(0).expand(raw.sizes().slice(0, raw.dim() - 2));
      auto turned_trans = trans, turned_root = root;  // turn() rebinds them to new tensors
      turn(turned_trans, turned_root, yaw);
      trans.copy_(turned_trans);
      root.copy_(turned_root);
    }
    raw.narrow(-1, 0, 3).add_(a.narrow(0, 0, 3));
  }
  return raw;
}

void Tokenizer::apply(MotionClip& clip, const torch::Tensor& output, const torch::Tensor& anchor) const {
  apply_part_features(clip, part_, raw_output(output, anchor), RootMode::global, anchor);
}

torch::Tensor Tokenizer::encode(const MotionClip& clip) {
  if (clip.skeleton.num_joints() != skeleton_.num_joints())
    throw UserError("tokenizer " + part_.name + "/" + domain_ + ": clip has " +
                    std::to_string(clip.skeleton.num_joints()) + " joints, its skeleton " + quote(skeleton_.name) +
                    " has " + std::to_string(skeleton_.num_joints()));
  torch::NoGradGuard no_grad;
  return model_->encode(features(clip).local.unsqueeze(0)).squeeze(0);
}

torch::Tensor Tokenizer::decode(const torch::Tensor& ids, int64_t frames) {
  torch::NoGradGuard no_grad;
  return model_->decode(ids.reshape({1, -1}), frames).squeeze(0);
}

void Tokenizer::save_meta(const std::string& dir) const {
  fs::make_directories(dir);
  Json j;
  j["format"] = kTokenizerFormat;
  j["part"] = config::to_json(part_);
  j["domain"] = domain_;
  j["fps"] = fps_;
  j["skeleton"] = skeleton_to_json(skeleton_);
  j["model"] = config::to_json(options_);
  j["model"]["input_dim"] = options_.input_dim;
  fs::write_file_atomic(fs::join(dir, "tokenizer.json"), j.dump(2) + "\n");
  local_.save(fs::join(dir, "normalizer_local.pt"));
  global_.save(fs::join(dir, "normalizer_global.pt"));
}

bool Tokenizer::writes_rotations() const { return part_.pca_components == 0 || local_.has_pca_basis(); }

void warn_left_at_rest(const Tokenizer& tok) {
  // An official hand tokenizer imported without MANO's basis: its coefficients cannot become rotations.
  static std::once_flag once;
  std::call_once(once, [&] {
    log::warn("tokenizers",
              "the {} (and any other such part) left at rest: its tokens are {} MANO PCA coefficients and the "
              "import had no SMPL-X model file (ude2-data import-official --smplx-model SMPLX_NEUTRAL.npz gives "
              "their basis)",
              tok.part().name, tok.part().pca_components);
  });
}

void Tokenizer::set_identity_normalizers(const torch::Tensor& pca_mean, const torch::Tensor& pca_basis) {
  local_.set(torch::zeros({local_.dim()}), torch::ones({local_.dim()}), pca_mean, pca_basis);
  global_.set(torch::zeros({global_.dim()}), torch::ones({global_.dim()}), pca_mean, pca_basis);
}

void Tokenizer::load_normalizers(const std::string& dir) {
  local_.load(fs::join(dir, "normalizer_local.pt"));
  global_.load(fs::join(dir, "normalizer_global.pt"));
}

void Tokenizer::save(const std::string& dir) const {
  save_meta(dir);
  save_module(*const_cast<VqVae&>(model_), fs::join(dir, "model.pt"));
}

std::unique_ptr<Tokenizer> Tokenizer::load(const std::string& dir) {
  const std::string meta = fs::join(dir, "tokenizer.json");
  if (!fs::exists(meta)) throw UserError(meta + ": no such file (expected a tokenizer directory or checkpoint)");
  const Json j = read_json(meta);
  const int format = static_cast<int>(config::json_int(j, "format", 0, meta + ": format", 0, 1 << 30));
  if (format > kTokenizerFormat)
    throw UserError(meta + ": tokenizer format " + std::to_string(format) + " is newer than this build reads (" +
                    std::to_string(kTokenizerFormat) + ")");
  PartSpec part;
  VqVaeOptions options;
  config::Sources sources;
  sources.root = meta;
  if (!j.contains("part") || !j.contains("model") || !j.contains("skeleton"))
    throw UserError(meta + ": expected the keys part, model and skeleton");
  Json model = j.at("model");
  options.input_dim = model.value("input_dim", int64_t{0});
  model.erase("input_dim");
  const Json wrapped = Json{{"part", j.at("part")}, {"model", model}};
  config::Reader root(&wrapped, "", &sources);
  root.section("part", part);
  root.section("model", options);
  auto t = std::make_unique<Tokenizer>(part, j.value("domain", std::string("text")),
                                       skeleton_from_json(j.at("skeleton"), meta), j.value("fps", 30.0), options);
  if (t->options_.input_dim != options.input_dim)
    throw UserError(meta + ": model.input_dim = " + std::to_string(options.input_dim) + " but part " +
                    quote(part.name) + " gives " + std::to_string(t->options_.input_dim));
  t->load_normalizers(dir);
  load_module(*t->model_, fs::join(dir, "model.pt"));
  t->model_->eval();
  return t;
}

// ---------------------------------------------------------------- sets

void TokenizerSet::add(std::unique_ptr<Tokenizer> tokenizer, const std::string& source_dir) {
  const auto key = std::make_pair(tokenizer->part().name, tokenizer->domain());
  if (entries_.count(key))
    throw UserError("tokenizer set: two tokenizers for part " + quote(key.first) + " and domain " + quote(key.second) +
                    (source_dir.empty() ? "" : " (" + source_dir + ")"));
  entries_[key] = Entry{std::move(tokenizer), source_dir};
}

void TokenizerSet::add(const std::string& tokenizer_dir) { add(Tokenizer::load(tokenizer_dir), tokenizer_dir); }

TokenizerSet TokenizerSet::load(const std::string& dir) {
  TokenizerSet set;
  const std::string index = fs::join(dir, "tokenizers.json");
  if (!fs::exists(index)) {
    set.add(dir);
    return set;
  }
  const Json j = read_json(index);
  const int64_t format = config::json_int(j, "format", 0, index + ": format", 0, 1 << 30);
  if (format > kTokenizerFormat)
    throw UserError(index + ": format " + std::to_string(format) + " is newer than this build reads");
  if (!j.contains("entries") || !j["entries"].is_array())
    throw UserError(index + ": entries: missing; expected [{\"part\", \"domain\", \"dir\"}]");
  for (const auto& e : j["entries"]) set.add(fs::join(dir, e.value("dir", std::string())));
  return set;
}

void TokenizerSet::save(const std::string& dir) const {
  fs::make_directories(dir);
  Json j;
  j["format"] = kTokenizerFormat;
  j["entries"] = Json::array();
  for (const auto& [key, e] : entries_) {
    const std::string sub = key.first + "_" + key.second;
    const std::string to = fs::join(dir, sub);
    if (!e.source_dir.empty() && std::filesystem::exists(e.source_dir) &&
        std::filesystem::absolute(e.source_dir) != std::filesystem::absolute(to))
      copy_tokenizer_files(e.source_dir, to);
    else if (e.source_dir.empty()) e.tokenizer->save(to);
    j["entries"].push_back({{"part", key.first}, {"domain", key.second}, {"dir", sub}});
  }
  fs::write_file_atomic(fs::join(dir, "tokenizers.json"), j.dump(2) + "\n");
}

Tokenizer& TokenizerSet::at(const std::string& part, const std::string& domain) {
  auto it = entries_.find({part, domain});
  if (it == entries_.end()) {
    std::string have;
    for (const auto& [key, e] : entries_) have += (have.empty() ? "" : ", ") + key.first + "/" + key.second;
    throw UserError("tokenizer set: no tokenizer for part " + quote(part) + " and domain " + quote(domain) +
                    "; it has " + (have.empty() ? "none" : have));
  }
  return *it->second.tokenizer;
}

std::vector<std::pair<std::string, std::string>> TokenizerSet::keys() const {
  std::vector<std::pair<std::string, std::string>> out;
  for (const auto& [key, e] : entries_) out.push_back(key);
  return out;
}

PartTokens TokenizerSet::encode(const MotionClip& clip, const std::string& domain) {
  PartTokens out;
  for (auto& [key, e] : entries_)
    if (key.second == domain) out[key.first] = e.tokenizer->encode(clip);
  if (out.empty()) throw UserError("tokenizer set: no tokenizer for domain " + quote(domain));
  return out;
}

torch::Tensor TokenizerSet::anchor(const MotionClip& clip, const std::string& domain) const {
  for (const auto& [key, e] : entries_)
    if (key.second == domain && e.tokenizer->part().root) return e.tokenizer->features(clip).anchor;
  return clip.root_translation[0].to(torch::kFloat);
}

MotionClip TokenizerSet::decode(const PartTokens& ids, const std::string& domain, int64_t frames,
                                const torch::Tensor& anchor) {
  Tokenizer* first = nullptr;
  int64_t n = frames;
  std::string lengths;
  bool differ = false;
  for (auto& [part, t] : ids) {
    Tokenizer& tok = at(part, domain);
    const int64_t part_frames = t.numel() * tok.factor();
    lengths += (lengths.empty() ? "" : ", ") + part + " " + std::to_string(part_frames);
    if (!first) {
      first = &tok;
      if (frames < 0) n = part_frames;
    } else if (frames < 0 && part_frames != n) {
      differ = true;
    }
  }
  if (!first) throw UserError("tokenizer set: no token ids to decode");
  if (differ)
    throw UserError("tokenizer set: parts decode to different lengths (" + lengths +
                    " frames); give the frame count to decode them to");
  MotionClip clip;
  clip.skeleton = first->skeleton();
  clip.fps = first->fps();
  clip.root_translation = torch::zeros({n, 3});
  clip.rotations = torch::zeros({n, clip.skeleton.num_joints(), 3});
  for (auto& [part, t] : ids) {
    Tokenizer& tok = at(part, domain);
    if (tok.skeleton().num_joints() != clip.skeleton.num_joints())
      throw UserError("tokenizer set: part " + quote(part) + " has another skeleton than part " +
                      quote(first->part().name));
    if (!tok.writes_rotations()) {
      warn_left_at_rest(tok);
      continue;
    }
    tok.apply(clip, tok.decode(t, n), anchor.defined() ? anchor : torch::zeros({3}));
  }
  return clip;
}

}  // namespace ude2::tokenizers
