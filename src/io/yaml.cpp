#include "io/yaml.h"

#include <cmath>
#include <fstream>
#include <limits>
#include <regex>
#include <sstream>

#include <yaml-cpp/yaml.h>

#include "core/error.h"
#include "core/log.h"

namespace ude2::io {
namespace {

// A plain scalar under YAML 1.2's core schema.
Json plain_scalar(const std::string& s) {
  static const std::regex null_re("^(|~|null|Null|NULL)$");
  static const std::regex true_re("^(true|True|TRUE)$");
  static const std::regex false_re("^(false|False|FALSE)$");
  static const std::regex int_re("^[-+]?[0-9]+$");
  static const std::regex hex_re("^0x[0-9a-fA-F]+$");
  static const std::regex oct_re("^0o[0-7]+$");
  static const std::regex float_re("^[-+]?(\\.[0-9]+|[0-9]+(\\.[0-9]*)?)([eE][-+]?[0-9]+)?$");
  static const std::regex inf_re("^[-+]?\\.(inf|Inf|INF)$");
  static const std::regex nan_re("^\\.(nan|NaN|NAN)$");
  if (std::regex_match(s, null_re)) return nullptr;
  if (std::regex_match(s, true_re)) return true;
  if (std::regex_match(s, false_re)) return false;
  try {
    if (std::regex_match(s, int_re)) return static_cast<int64_t>(std::stoll(s));
    if (std::regex_match(s, hex_re)) return static_cast<int64_t>(std::stoull(s.substr(2), nullptr, 16));
    if (std::regex_match(s, oct_re)) return static_cast<int64_t>(std::stoull(s.substr(2), nullptr, 8));
  } catch (const std::out_of_range&) {
    return std::stod(s);  // an integer past int64 becomes its nearest double
  }
  if (std::regex_match(s, float_re)) return std::stod(s);
  if (std::regex_match(s, inf_re))
    return s[0] == '-' ? -std::numeric_limits<double>::infinity() : std::numeric_limits<double>::infinity();
  if (std::regex_match(s, nan_re)) return std::numeric_limits<double>::quiet_NaN();
  return s;
}

std::string where(const std::string& name, const YAML::Mark& mark) {
  if (mark.is_null()) return name;
  return name + ":" + std::to_string(mark.line + 1) + ":" + std::to_string(mark.column + 1);
}

Json to_json(const YAML::Node& node, const std::string& name) {
  switch (node.Type()) {
    case YAML::NodeType::Undefined:
    case YAML::NodeType::Null: return nullptr;
    case YAML::NodeType::Scalar:
      // "?" is a plain scalar's non-specific tag; quoted scalars carry "!" and stay strings.
      return node.Tag() == "?" ? plain_scalar(node.Scalar()) : Json(node.Scalar());
    case YAML::NodeType::Sequence: {
      Json out = Json::array();
      for (const auto& item : node) out.push_back(to_json(item, name));
      return out;
    }
    case YAML::NodeType::Map: {
      Json out = Json::object();
      for (const auto& kv : node) {
        if (!kv.first.IsScalar())
          throw UserError(where(name, kv.first.Mark()) + ": a mapping key must be a scalar (a name), got a " +
                          (kv.first.IsMap() ? "mapping" : "sequence"));
        const std::string& key = kv.first.Scalar();
        // PyYAML, which wrote and reads the official configs, keeps the last of repeated keys (config_exp1.yaml
        // repeats attention_ndim); so does this, saying so.
        if (out.contains(key))
          log::warn("yaml", "{}: key '{}' repeated; its last value is kept, as PyYAML does",
                    where(name, kv.first.Mark()), key);
        out[key] = to_json(kv.second, name);
      }
      return out;
    }
  }
  return nullptr;
}

}  // namespace

Json parse_yaml(const std::string& text, const std::string& name) {
  std::vector<YAML::Node> docs;
  try {
    docs = YAML::LoadAll(text);
  } catch (const YAML::Exception& e) {
    throw UserError(where(name, e.mark) + ": not valid YAML: " + e.msg);
  }
  if (docs.size() > 1)
    throw UserError(name + ": holds " + std::to_string(docs.size()) + " YAML documents; expected one");
  if (docs.empty()) return nullptr;
  return to_json(docs.front(), name);
}

Json read_yaml_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw UserError(path + ": cannot open the YAML file");
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) throw UserError(path + ": cannot read the YAML file");
  return parse_yaml(text.str(), path);
}

}  // namespace ude2::io
