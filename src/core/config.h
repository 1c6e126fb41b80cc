// Configs: JSON files -> typed option structs, once, at start-up.
//
// A file may "extends" another (path relative to the file; deep merge, the extending file wins;
// chains allowed, cycles detected). Any key may be overridden from the command line with
// "--set a.b.c=value" (value parsed as JSON, or taken as a string when it is not JSON).
// Option structs are described once by a `describe(V& v, Options& o)` function template that
// both reads (config::Reader) and writes (config::Writer) them, so the resolved config printed
// and saved is exactly what was parsed, defaults included.
#pragma once

#include <cstdint>

#include <map>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/error.h"

namespace ude2 {
using Json = nlohmann::json;
}

namespace ude2::config {

// Where each key of a resolved config came from (a file path or "--set"), by dotted key path.
class Sources {
 public:
  void set(const std::string& key_path, const std::string& source) { by_path_[key_path] = source; }
  // The source of the longest recorded prefix of `key_path`, else the root file.
  std::string of(const std::string& key_path) const;
  std::string root;  // the file named on the command line
 private:
  std::map<std::string, std::string> by_path_;
};

struct Document {
  Json json = Json::object();
  Sources sources;
};

// Read `path`, following its "extends" chain. UserError for a missing file, bad JSON, a missing
// extends target or a cycle; each message names the file.
Document load(const std::string& path);

// Parse a JSON text as a document (for tests and embedded configs); `name` stands in for the file.
Document from_string(const std::string& text, const std::string& name);

// JSON text as a value: UserError "<name>: invalid JSON: ..." when malformed, and "<name>: line L: JSON nested
// deeper than 128 levels" before parsing anything deeper (nlohmann's parser and destructor recurse: 100,000
// levels overflowed the stack). Every JSON file ude2 reads goes through it.
Json parse_json(const std::string& text, const std::string& name);

// An integer from a JSON value read from a file: a JSON integer, or a float with an integral value, within
// [lo, hi]; otherwise a UserError "<what> = <value>: expected an integer [in [lo, hi]]". (nlohmann's get<int64_t>()
// casts a float such as 2e76 as it is, which is undefined behaviour.) A missing value: `fallback` when given.
int64_t json_int(const Json& v, const std::string& what, int64_t lo = INT64_MIN, int64_t hi = INT64_MAX);
int64_t json_int(const Json& object, const char* key, int64_t fallback, const std::string& what, int64_t lo = INT64_MIN,
                 int64_t hi = INT64_MAX);

// Apply one "a.b.c=value" override.
void apply_override(Document& doc, const std::string& assignment);

// Recursive merge: objects merge key by key, anything else in `over` replaces `base`.
void deep_merge(Json& base, const Json& over);

// A value rule checked when a field is read; its text is what an error says is allowed.
struct Rule {
  std::optional<double> min;        // lower bound
  std::optional<double> max;        // upper bound
  bool min_exclusive = false;       // min itself is not allowed
  std::vector<std::string> one_of;  // allowed strings (empty: any)
  std::string describe() const;
};
Rule at_least(double v);
Rule greater_than(double v);
Rule in_range(double lo, double hi);
Rule one_of(std::vector<std::string> choices);

// Reads option structs from a JSON object, checking types, rules and unknown keys.
class Reader {
 public:
  Reader(const Json* object, std::string path, const Sources* sources);

  void field(const char* key, bool& value, const Rule& rule = {});
  void field(const char* key, int& value, const Rule& rule = {});
  void field(const char* key, int64_t& value, const Rule& rule = {});
  void field(const char* key, double& value, const Rule& rule = {});
  void field(const char* key, std::string& value, const Rule& rule = {});
  void field(const char* key, std::vector<std::string>& value, const Rule& rule = {});
  void field(const char* key, std::vector<int64_t>& value, const Rule& rule = {});
  void field(const char* key, std::vector<double>& value, const Rule& rule = {});
  // A sub-tree taken as it is (a kind-specific section parsed later by its owner).
  void field(const char* key, Json& value, const Rule& rule = {});

  template <class S>
  void section(const char* key, S& options) {
    Reader sub = child(key);
    describe(sub, options);
    sub.finish();
  }

  template <class S>
  void sections(const char* key, std::vector<S>& list) {
    const Json* array = take(key);
    if (!array) return;
    if (!array->is_array()) fail(key, *array, "expected an array of objects");
    list.clear();
    for (size_t i = 0; i < array->size(); ++i) {
      const Json& item = (*array)[i];
      const std::string item_path = join(key) + "[" + std::to_string(i) + "]";
      if (!item.is_object()) fail_path(item_path, item, "expected an object");
      Reader sub(&item, item_path, sources_);
      S options;
      describe(sub, options);
      sub.finish();
      list.push_back(options);
    }
  }

  // `old_key` is an earlier name of `new_key` (call it before the field): a config that still uses it is read
  // as if it said `new_key` (with a warning naming both), so older configs and checkpoints keep loading; both
  // at once is an error.
  void renamed(const char* old_key, const char* new_key);
  // A reader over the sub-object `key` (an empty object when absent); marks `key` as known.
  Reader child(const char* key);
  // Throws for keys of this object that no field() or section() asked for.
  void finish() const;

  bool has(const char* key) const;
  const std::string& path() const { return path_; }
  [[noreturn]] void fail(const char* key, const Json& value, const std::string& what) const;
  [[noreturn]] void fail_path(const std::string& key_path, const Json& value, const std::string& what) const;

 private:
  const Json* take(const char* key);
  std::string join(const char* key) const;
  void check_number(const char* key, const Json& v, double x, const Rule& rule) const;

  const Json* object_;
  std::string path_;
  const Sources* sources_;
  std::set<std::string> known_;
  std::map<std::string, std::string> renamed_;  // new key -> the old key this config uses for it
};

// Writes option structs back to JSON (the resolved config).
class Writer {
 public:
  void renamed(const char*, const char*) {}  // the resolved config says only the new name
  template <class T>
  void field(const char* key, const T& value, const Rule& = {}) {
    out[key] = value;
  }
  void field(const char* key, const Json& value, const Rule& = {}) {
    if (!value.is_null()) out[key] = value;
  }
  template <class S>
  void section(const char* key, S& options) {
    Writer sub;
    describe(sub, options);
    out[key] = sub.out;
  }
  template <class S>
  void sections(const char* key, std::vector<S>& list) {
    Json array = Json::array();
    for (auto& item : list) {
      Writer sub;
      describe(sub, item);
      array.push_back(sub.out);
    }
    out[key] = array;
  }
  Json out = Json::object();
};

// Parse a whole document into T (`describe(Reader&, T&)` must exist).
template <class T>
T parse(const Document& doc) {
  if (!doc.json.is_object()) throw UserError(doc.sources.root + ": expected a JSON object at the top level");
  T options;
  Reader reader(&doc.json, "", &doc.sources);
  describe(reader, options);
  reader.finish();
  return options;
}

template <class T>
Json to_json(T options) {
  Writer writer;
  describe(writer, options);
  return writer.out;
}

// The closest of `candidates` to `word` by edit distance, or "" when none is close.
std::string closest_match(const std::string& word, const std::vector<std::string>& candidates);

}  // namespace ude2::config
