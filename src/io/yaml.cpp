#include "io/yaml.h"

#include <cerrno>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <regex>
#include <sstream>

#include <csignal>
#include <sys/wait.h>
#include <unistd.h>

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

Json to_json(const YAML::Node& node, const std::string& name, std::vector<std::string>& warnings) {
  switch (node.Type()) {
    case YAML::NodeType::Undefined:
    case YAML::NodeType::Null: return nullptr;
    case YAML::NodeType::Scalar:
      // "?" is a plain scalar's non-specific tag; quoted scalars carry "!" and stay strings.
      return node.Tag() == "?" ? plain_scalar(node.Scalar()) : Json(node.Scalar());
    case YAML::NodeType::Sequence: {
      Json out = Json::array();
      for (const auto& item : node) out.push_back(to_json(item, name, warnings));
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
          warnings.push_back(where(name, kv.first.Mark()) + ": key '" + key +
                             "' repeated; its last value is kept, as PyYAML does");
        out[key] = to_json(kv.second, name, warnings);
      }
      return out;
    }
  }
  return nullptr;
}

Json parse_here(const std::string& text, const std::string& name, std::vector<std::string>& warnings) {
  std::vector<YAML::Node> docs;
  try {
    docs = YAML::LoadAll(text);
  } catch (const YAML::Exception& e) {
    throw UserError(where(name, e.mark) + ": not valid YAML: " + e.msg);
  }
  if (docs.size() > 1)
    throw UserError(name + ": holds " + std::to_string(docs.size()) + " YAML documents; expected one");
  if (docs.empty()) return nullptr;
  return to_json(docs.front(), name, warnings);
}

constexpr unsigned kParseSeconds = 2;

}  // namespace

// yaml-cpp 0.7 never returns on some malformed input: a ',' outside any flow collection (", 1", or "- 1\n, 2")
// spins its parser, allocating as it goes. So the parse runs in a child process with an alarm, which hands back
// the value (CBOR: NaN and infinities survive), the UserError's message or the warnings; the parent logs them.
Json parse_yaml(const std::string& text, const std::string& name) {
  int fds[2];
  if (::pipe(fds) != 0) throw UserError(name + ": cannot parse the YAML (no pipe: " + std::strerror(errno) + ")");
  const pid_t pid = ::fork();
  if (pid < 0) {
    ::close(fds[0]);
    ::close(fds[1]);
    throw UserError(name + ": cannot parse the YAML (no process: " + std::strerror(errno) + ")");
  }
  if (pid == 0) {
    ::close(fds[0]);
    ::signal(SIGALRM, SIG_DFL);  // an inherited handler (libFuzzer's, a caller's) must not keep it alive
    ::alarm(kParseSeconds);
    Json reply;
    try {
      std::vector<std::string> warnings;
      reply["value"] = parse_here(text, name, warnings);
      reply["warnings"] = warnings;
    } catch (const std::exception& e) {
      reply = Json{{"error", e.what()}};
    }
    const auto bytes = Json::to_cbor(reply);
    size_t done = 0;
    while (done < bytes.size()) {
      const ssize_t n = ::write(fds[1], bytes.data() + done, bytes.size() - done);
      if (n <= 0) break;
      done += static_cast<size_t>(n);
    }
    ::_exit(0);
  }
  ::close(fds[1]);
  std::vector<uint8_t> bytes;
  uint8_t buf[65536];
  for (;;) {
    const ssize_t n = ::read(fds[0], buf, sizeof buf);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    bytes.insert(bytes.end(), buf, buf + n);
  }
  ::close(fds[0]);
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (!WIFEXITED(status) || bytes.empty())
    throw UserError(name + ": not valid YAML: yaml-cpp did not finish parsing it in " + std::to_string(kParseSeconds) +
                    " s (it loops on some malformed YAML, such as a ',' outside any [...] or {...})");
  const Json reply = Json::from_cbor(bytes);
  if (reply.contains("error")) throw UserError(reply["error"].get<std::string>());
  for (const auto& w : reply["warnings"]) log::warn("yaml", "{}", w.get<std::string>());
  return reply["value"];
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
