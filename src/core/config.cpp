#include "core/config.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <mutex>
#include <sstream>

#include "core/fs.h"
#include "core/log.h"

namespace ude2::config {

namespace stdfs = std::filesystem;

std::string Sources::of(const std::string& key_path) const {
  std::string p = key_path;
  while (true) {
    auto it = by_path_.find(p);
    if (it != by_path_.end()) return it->second;
    const size_t cut = p.find_last_of(".[");
    if (cut == std::string::npos || p.empty()) break;
    p = p.substr(0, cut);
  }
  return root;
}

namespace {

std::string type_name(const Json& v) {
  switch (v.type()) {
    case Json::value_t::null: return "null";
    case Json::value_t::boolean: return "a boolean";
    case Json::value_t::string: return "a string";
    case Json::value_t::array: return "an array";
    case Json::value_t::object: return "an object";
    case Json::value_t::number_float: return "a number";
    default: return "an integer";
  }
}

// Shown value in messages: compact JSON, cut when long.
std::string shown(const Json& v) {
  std::string s = v.dump();
  if (s.size() > 60) s = s.substr(0, 57) + "...";
  return s;
}

std::string join_path(const std::string& prefix, const std::string& key) {
  return prefix.empty() ? key : prefix + "." + key;
}

void record_sources(const Json& j, const std::string& path, const std::string& source, Sources& sources) {
  if (!path.empty()) sources.set(path, source);
  if (j.is_object())
    for (auto it = j.begin(); it != j.end(); ++it)
      record_sources(it.value(), join_path(path, it.key()), source, sources);
}

Json parse_json_text(const std::string& text, const std::string& name) {
  constexpr int kMaxDepth = 128;
  int depth = 0;
  int64_t line = 1;
  bool in_string = false, escaped = false;
  for (const char c : text) {
    if (c == '\n') ++line;
    if (in_string) {
      if (escaped) escaped = false;
      else if (c == '\\') escaped = true;
      else if (c == '"') in_string = false;
      continue;
    }
    if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > kMaxDepth)
        throw UserError(name + ": line " + std::to_string(line) + ": JSON nested deeper than " +
                        std::to_string(kMaxDepth) + " levels");
    } else if (c == ']' || c == '}') {
      --depth;
    }
  }
  try {
    return Json::parse(text);
  } catch (const Json::exception& e) {  // parse_error, and out_of_range for a number like 1e400
    std::string what = e.what();
    const size_t cut = what.find("] ");
    if (cut != std::string::npos) what = what.substr(cut + 2);
    throw UserError(name + ": invalid JSON: " + what);
  }
}

void load_into(const std::string& path, Document& doc, std::vector<std::string>& stack) {
  std::error_code ec;
  const std::string canonical = stdfs::weakly_canonical(path, ec).string();
  for (const auto& open : stack) {
    if (open == canonical) {
      std::string chain;
      for (const auto& s : stack) chain += s + " -> ";
      throw UserError(path + ": extends cycle: " + chain + canonical);
    }
  }
  // A config is a regular file of reasonable size ("extends": "/dev/zero" read until memory ran out).
  std::error_code fec;
  const auto status = stdfs::status(path, fec);
  if (!fec && stdfs::exists(status) && !stdfs::is_regular_file(status))
    throw UserError(path + ": not a regular file; expected a JSON config file");
  constexpr uintmax_t kMaxConfigBytes = 16u << 20;
  if (!fec && stdfs::is_regular_file(status) && stdfs::file_size(path, fec) > kMaxConfigBytes && !fec)
    throw UserError(path + ": " + std::to_string(stdfs::file_size(path)) + " bytes; a config is at most 16 MB");
  Json j = parse_json_text(fs::read_file(path), path);
  if (!j.is_object()) throw UserError(path + ": expected a JSON object at the top level, got " + type_name(j));
  stack.push_back(canonical);
  if (j.contains("extends")) {
    std::vector<std::string> parents;
    const Json& e = j["extends"];
    if (e.is_string()) {
      parents.push_back(e.get<std::string>());
    } else if (e.is_array() && std::all_of(e.begin(), e.end(), [](const Json& x) { return x.is_string(); })) {
      for (const auto& x : e) parents.push_back(x.get<std::string>());
    } else {
      throw UserError(path + ": extends = " + shown(e) + ": expected a file path or an array of file paths");
    }
    for (const auto& parent : parents) {
      const std::string target = (stdfs::path(path).parent_path() / parent).lexically_normal().string();
      if (!fs::exists(target))
        throw UserError(
            path + ": extends: file " + quote(target) + " does not exist (paths are relative to " +
            quote(stdfs::path(path).parent_path().string().empty() ? "." : stdfs::path(path).parent_path().string()) +
            ")");
      load_into(target, doc, stack);
    }
    j.erase("extends");
  }
  stack.pop_back();
  deep_merge(doc.json, j);
  record_sources(j, "", path, doc.sources);
}

}  // namespace

void deep_merge(Json& base, const Json& over) {
  if (!base.is_object() || !over.is_object()) {
    base = over;
    return;
  }
  for (auto it = over.begin(); it != over.end(); ++it) {
    if (base.contains(it.key()) && base[it.key()].is_object() && it.value().is_object())
      deep_merge(base[it.key()], it.value());
    else base[it.key()] = it.value();
  }
}

Document load(const std::string& path) {
  Document doc;
  doc.sources.root = path;
  std::vector<std::string> stack;
  load_into(path, doc, stack);
  return doc;
}

Json parse_json(const std::string& text, const std::string& name) { return parse_json_text(text, name); }

Document from_string(const std::string& text, const std::string& name) {
  Document doc;
  doc.sources.root = name;
  doc.json = parse_json_text(text, name);
  if (!doc.json.is_object()) throw UserError(name + ": expected a JSON object at the top level");
  if (doc.json.contains("extends")) throw UserError(name + ": extends is only allowed in config files");
  record_sources(doc.json, "", name, doc.sources);
  return doc;
}

int64_t json_int(const Json& v, const std::string& what, int64_t lo, int64_t hi) {
  const auto bad = [&] {
    const bool any = lo == INT64_MIN && hi == INT64_MAX;
    throw UserError(what + " = " + v.dump() + ": expected an integer" +
                    (any ? std::string() : " in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]"));
  };
  int64_t out = 0;
  if (v.is_number_unsigned()) {
    const uint64_t u = v.get<uint64_t>();
    if (u > static_cast<uint64_t>(INT64_MAX)) bad();
    out = static_cast<int64_t>(u);
  } else if (v.is_number_integer()) {
    out = v.get<int64_t>();
  } else if (v.is_number_float()) {
    const double d = v.get<double>();
    // 2^63 is exactly representable; every double below it in magnitude converts without overflow.
    if (!std::isfinite(d) || d != std::floor(d) || d >= 9223372036854775808.0 || d < -9223372036854775808.0) bad();
    out = static_cast<int64_t>(d);
  } else {
    bad();
  }
  if (out < lo || out > hi) bad();
  return out;
}

int64_t json_int(const Json& object, const char* key, int64_t fallback, const std::string& what, int64_t lo,
                 int64_t hi) {
  if (!object.is_object() || !object.contains(key)) return fallback;
  return json_int(object.at(key), what, lo, hi);
}

void apply_override(Document& doc, const std::string& assignment) {
  try {
    (void)Json(assignment).dump();  // a config is JSON text: UTF-8 (nlohmann's parser holds files to it)
  } catch (const Json::type_error& e) {
    const std::string what = e.what();
    const size_t at = what.find("at index ");
    throw UserError("--set: not valid UTF-8 (byte " +
                    (at == std::string::npos ? std::string("?") : what.substr(at + 9, what.find(':', at) - at - 9)) +
                    " of the assignment); a config value is UTF-8 text");
  }
  const size_t eq = assignment.find('=');
  if (eq == std::string::npos || eq == 0)
    throw UserError("--set " + quote(assignment) + ": expected KEY=VALUE, e.g. train.max_steps=100");
  const std::string key_path = assignment.substr(0, eq);
  const std::string text = assignment.substr(eq + 1);
  std::vector<std::string> keys;
  std::stringstream ss(key_path);
  for (std::string k; std::getline(ss, k, '.');) keys.push_back(k);
  if (keys.empty() || std::any_of(keys.begin(), keys.end(), [](const std::string& k) { return k.empty(); }) ||
      key_path.back() == '.')
    throw UserError("--set " + quote(assignment) + ": key " + quote(key_path) + " has an empty part");
  Json value;
  try {
    value = parse_json_text(text, "--set " + key_path);
  } catch (const UserError& e) {
    if (std::string(e.what()).find("nested deeper") != std::string::npos) throw;
    value = text;  // a bare word is a string: --set run.name=foo
  }
  Json* node = &doc.json;
  std::string walked;
  for (size_t i = 0; i + 1 < keys.size(); ++i) {
    walked = join_path(walked, keys[i]);
    if (!node->contains(keys[i])) (*node)[keys[i]] = Json::object();
    node = &(*node)[keys[i]];
    if (!node->is_object())
      throw UserError("--set " + quote(assignment) + ": " + walked + " is " + type_name(*node) +
                      ", not an object, so it has no key " + quote(keys[i + 1]));
  }
  (*node)[keys.back()] = value;
  record_sources(value, key_path, "--set", doc.sources);
}

// ---- rules ----

std::string Rule::describe() const {
  std::ostringstream os;
  if (!one_of.empty()) {
    os << "one of ";
    for (size_t i = 0; i < one_of.size(); ++i) os << (i ? ", " : "") << '"' << one_of[i] << '"';
    return os.str();
  }
  if (min && max) {
    os << "in [" << *min << ", " << *max << "]";
  } else if (min) {
    os << (min_exclusive ? "> " : ">= ") << *min;
  } else if (max) {
    os << "<= " << *max;
  }
  return os.str();
}

Rule at_least(double v) {
  Rule r;
  r.min = v;
  return r;
}
Rule greater_than(double v) {
  Rule r;
  r.min = v;
  r.min_exclusive = true;
  return r;
}
Rule in_range(double lo, double hi) {
  Rule r;
  r.min = lo;
  r.max = hi;
  return r;
}
Rule one_of(std::vector<std::string> choices) {
  Rule r;
  r.one_of = std::move(choices);
  return r;
}

// ---- reader ----

Reader::Reader(const Json* object, std::string path, const Sources* sources)
    : object_(object), path_(std::move(path)), sources_(sources) {}

std::string Reader::join(const char* key) const { return join_path(path_, key); }

bool Reader::has(const char* key) const { return object_ && object_->contains(key); }

const Json* Reader::take(const char* key) {
  known_.insert(key);
  if (!object_) return nullptr;
  if (object_->contains(key)) return &(*object_)[key];
  const auto old = renamed_.find(key);
  if (old != renamed_.end()) return &(*object_)[old->second];
  return nullptr;
}

void Reader::renamed(const char* old_key, const char* new_key) {
  known_.insert(old_key);
  if (!object_ || !object_->contains(old_key)) return;
  if (object_->contains(new_key))
    fail(old_key, (*object_)[old_key],
         std::string("the old name of ") + join(new_key) + ", which is also set; keep one");
  renamed_[new_key] = old_key;
  // Once per file and key: a table loads the same checkpoint for several rows.
  static std::mutex mutex;
  static std::set<std::string> warned;
  const std::string where = sources_ ? sources_->of(join(old_key)) : join(old_key);
  {
    std::lock_guard<std::mutex> lock(mutex);
    if (!warned.insert(where + "\n" + join(old_key)).second) return;
  }
  log::warn("config", "{}: {} is now called {}; read as {}", where, join(old_key), new_key, join(new_key));
}

void Reader::fail(const char* key, const Json& value, const std::string& what) const {
  fail_path(join(key), value, what);
}

void Reader::fail_path(const std::string& key_path, const Json& value, const std::string& what) const {
  const std::string source = sources_ ? sources_->of(key_path) : std::string("config");
  throw UserError(source + ": " + key_path + " = " + shown(value) + ": " + what);
}

void Reader::check_number(const char* key, const Json& v, double x, const Rule& rule) const {
  bool ok = std::isfinite(x);
  if (rule.min) ok = ok && (rule.min_exclusive ? x > *rule.min : x >= *rule.min);
  if (rule.max) ok = ok && x <= *rule.max;
  if (!ok) fail(key, v, "must be " + rule.describe());
}

void Reader::field(const char* key, bool& value, const Rule&) {
  const Json* v = take(key);
  if (!v) return;
  if (!v->is_boolean()) fail(key, *v, "expected true or false, got " + type_name(*v));
  value = v->get<bool>();
}

void Reader::field(const char* key, int64_t& value, const Rule& rule) {
  const Json* v = take(key);
  if (!v) return;
  if (v->is_number_float()) {
    const double d = v->get<double>();
    if (std::floor(d) != d || std::fabs(d) > 9.0e15) fail(key, *v, "expected an integer, got a fractional number");
    value = static_cast<int64_t>(d);
  } else if (v->is_number_integer()) {
    value = v->get<int64_t>();
  } else {
    fail(key, *v, "expected an integer, got " + type_name(*v));
  }
  check_number(key, *v, static_cast<double>(value), rule);
}

void Reader::field(const char* key, int& value, const Rule& rule) {
  int64_t wide = value;
  field(key, wide, rule);
  if (wide < INT32_MIN || wide > INT32_MAX) fail(key, (*object_)[key], "out of the 32-bit integer range");
  value = static_cast<int>(wide);
}

void Reader::field(const char* key, double& value, const Rule& rule) {
  const Json* v = take(key);
  if (!v) return;
  if (!v->is_number()) fail(key, *v, "expected a number, got " + type_name(*v));
  value = v->get<double>();
  check_number(key, *v, value, rule);
}

void Reader::field(const char* key, std::string& value, const Rule& rule) {
  const Json* v = take(key);
  if (!v) return;
  if (!v->is_string()) fail(key, *v, "expected a string, got " + type_name(*v));
  const std::string s = v->get<std::string>();
  if (!rule.one_of.empty() && std::find(rule.one_of.begin(), rule.one_of.end(), s) == rule.one_of.end()) {
    std::string hint;
    const std::string close = closest_match(s, rule.one_of);
    if (!close.empty()) hint = " (did you mean \"" + close + "\"?)";
    fail(key, *v, "must be " + rule.describe() + hint);
  }
  value = s;
}

void Reader::field(const char* key, std::vector<std::string>& value, const Rule& rule) {
  const Json* v = take(key);
  if (!v) return;
  if (!v->is_array()) fail(key, *v, "expected an array of strings, got " + type_name(*v));
  std::vector<std::string> out;
  for (size_t i = 0; i < v->size(); ++i) {
    const Json& item = (*v)[i];
    const std::string item_path = join(key) + "[" + std::to_string(i) + "]";
    if (!item.is_string()) fail_path(item_path, item, "expected a string, got " + type_name(item));
    const std::string s = item.get<std::string>();
    if (!rule.one_of.empty() && std::find(rule.one_of.begin(), rule.one_of.end(), s) == rule.one_of.end())
      fail_path(item_path, item, "must be " + rule.describe());
    out.push_back(s);
  }
  value = out;
}

void Reader::field(const char* key, std::vector<int64_t>& value, const Rule& rule) {
  const Json* v = take(key);
  if (!v) return;
  if (!v->is_array()) fail(key, *v, "expected an array of integers, got " + type_name(*v));
  std::vector<int64_t> out;
  for (size_t i = 0; i < v->size(); ++i) {
    const Json& item = (*v)[i];
    const std::string item_path = join(key) + "[" + std::to_string(i) + "]";
    if (!item.is_number_integer()) fail_path(item_path, item, "expected an integer, got " + type_name(item));
    const int64_t x = item.get<int64_t>();
    if ((rule.min && (rule.min_exclusive ? x <= *rule.min : x < *rule.min)) || (rule.max && x > *rule.max))
      fail_path(item_path, item, "must be " + rule.describe());
    out.push_back(x);
  }
  value = out;
}

void Reader::field(const char* key, std::vector<double>& value, const Rule& rule) {
  const Json* v = take(key);
  if (!v) return;
  if (!v->is_array()) fail(key, *v, "expected an array of numbers, got " + type_name(*v));
  std::vector<double> out;
  for (size_t i = 0; i < v->size(); ++i) {
    const Json& item = (*v)[i];
    const std::string item_path = join(key) + "[" + std::to_string(i) + "]";
    if (!item.is_number()) fail_path(item_path, item, "expected a number, got " + type_name(item));
    const double x = item.get<double>();
    if (!std::isfinite(x) || (rule.min && (rule.min_exclusive ? x <= *rule.min : x < *rule.min)) ||
        (rule.max && x > *rule.max))
      fail_path(item_path, item, "must be " + rule.describe());
    out.push_back(x);
  }
  value = out;
}

void Reader::field(const char* key, Json& value, const Rule&) {
  const Json* v = take(key);
  if (!v) return;
  value = *v;
}

Reader Reader::child(const char* key) {
  static const Json kEmpty = Json::object();
  const Json* v = take(key);
  if (!v) return Reader(&kEmpty, join(key), sources_);
  if (!v->is_object()) fail(key, *v, "expected an object, got " + type_name(*v));
  return Reader(v, join(key), sources_);
}

void Reader::finish() const {
  if (!object_) return;
  for (auto it = object_->begin(); it != object_->end(); ++it) {
    if (known_.count(it.key())) continue;
    std::vector<std::string> allowed(known_.begin(), known_.end());
    std::string list;
    for (size_t i = 0; i < allowed.size(); ++i) list += (i ? ", " : "") + allowed[i];
    const std::string key_path = join(it.key().c_str());
    const std::string source = sources_ ? sources_->of(key_path) : std::string("config");
    std::string message = source + ": " + key_path + ": unknown key; allowed keys" +
                          (path_.empty() ? std::string() : " in " + path_) + ": " + (list.empty() ? "(none)" : list);
    const std::string close = closest_match(it.key(), allowed);
    if (!close.empty()) message += " (did you mean \"" + close + "\"?)";
    throw UserError(message);
  }
}

// ---- suggestions ----

namespace {
size_t edit_distance(const std::string& a, const std::string& b) {
  std::vector<size_t> prev(b.size() + 1), cur(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) prev[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    cur[0] = i;
    for (size_t j = 1; j <= b.size(); ++j) {
      const size_t sub = prev[j - 1] + (a[i - 1] == b[j - 1] ? 0 : 1);
      cur[j] = std::min({prev[j] + 1, cur[j - 1] + 1, sub});
    }
    std::swap(prev, cur);
  }
  return prev[b.size()];
}
}  // namespace

std::string closest_match(const std::string& word, const std::vector<std::string>& candidates) {
  std::string best;
  size_t best_distance = std::max<size_t>(2, word.size() / 3) + 1;
  for (const auto& c : candidates) {
    const size_t d = edit_distance(word, c);
    if (d < best_distance) {
      best_distance = d;
      best = c;
    }
  }
  return best;
}

}  // namespace ude2::config
