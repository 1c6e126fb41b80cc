#include "serve/request.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <map>
#include <set>

#include <fmt/format.h>

#include "core/error.h"
#include "core/runtime.h"

namespace ude2::serve {

namespace {

std::string lower(std::string s) {
  for (auto& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t");
  if (b == std::string::npos) return "";
  return s.substr(b, s.find_last_not_of(" \t") - b + 1);
}

// The value of parameter `key` in a header value such as `form-data; name="audio"; filename="a.wav"` ("" if absent).
std::string header_param(const std::string& value, const std::string& key) {
  size_t at = 0;
  while ((at = value.find(';', at)) != std::string::npos) {
    ++at;
    const auto eq = value.find('=', at);
    if (eq == std::string::npos) break;
    if (lower(trim(value.substr(at, eq - at))) != key) continue;
    std::string v = value.substr(eq + 1);
    if (!v.empty() && v[0] == '"') {
      const auto close = v.find('"', 1);
      return v.substr(1, close == std::string::npos ? std::string::npos : close - 1);
    }
    return trim(v.substr(0, v.find(';')));
  }
  return "";
}

std::string media_type(const std::string& content_type) {
  return lower(trim(content_type.substr(0, content_type.find(';'))));
}

[[noreturn]] void bad(const std::string& key, const std::string& what) { throw HttpError(400, key + ": " + what); }

double number(const Json& v, const std::string& key) {
  if (!v.is_number()) bad(key, "expected a number, got " + std::string(v.type_name()));
  const double x = v.get<double>();
  if (!std::isfinite(x)) bad(key, "expected a finite number");
  return x;
}

int64_t integer(const Json& v, const std::string& key, int64_t lo, int64_t hi) {
  const double x = number(v, key);
  if (x != std::floor(x) || x < static_cast<double>(lo) || x > static_cast<double>(hi))
    bad(key, "expected an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) + "], got " + v.dump());
  return static_cast<int64_t>(x);
}

std::string string(const Json& v, const std::string& key) {
  if (!v.is_string()) bad(key, "expected a string, got " + std::string(v.type_name()));
  return v.get<std::string>();
}

}  // namespace

Json parse_sampling(const Json& s) {
  if (!s.is_object()) bad("sampling", "expected an object");
  const std::map<std::string, std::string> kinds = {
      {"greedy", "greedy"}, {"sas", "semantic_aware"}, {"topk", "sample"}, {"topp", "sample"}};
  Json out = Json::object();
  for (const auto& [key, v] : s.items()) {
    const std::string where = "sampling." + key;
    if (key == "kind") {
      const std::string k = string(v, where);
      if (!kinds.count(k)) bad(where, "expected greedy, sas, topk or topp, got " + quote(k));
      out["kind"] = kinds.at(k);
      if (k == "topp" && !out.contains("top_p")) out["top_k"] = 0, out["top_p"] = 0.9;
    } else if (key == "temperature" || key == "sas_temperature") {
      const double x = number(v, where);
      if (x <= 0) bad(where, "expected a number > 0");
      out[key] = x;
    } else if (key == "top_k") {
      out[key] = integer(v, where, 0, 1 << 20);
    } else if (key == "top_p") {
      const double x = number(v, where);
      if (x <= 0 || x > 1) bad(where, "expected a number in (0, 1]");
      out[key] = x;
    } else if (key == "schedule") {
      const std::string k = string(v, where);
      if (k != "windows" && k != "official") bad(where, "expected windows or official, got " + quote(k));
      out[key] = k;
    } else {
      bad(where, "unknown key (known: kind, temperature, sas_temperature, top_k, top_p, schedule)");
    }
  }
  return out;
}

namespace {

std::vector<std::string> read_formats(const Json& v) {
  if (!v.is_array() || v.empty()) bad("formats", "expected a non-empty array of format names");
  std::vector<std::string> out;
  for (size_t i = 0; i < v.size(); ++i) {
    const std::string f = string(v[i], "formats[" + std::to_string(i) + "]");
    const auto& known = job_formats();
    if (std::none_of(known.begin(), known.end(), [&](const auto& k) { return k.first == f; }))
      bad("formats[" + std::to_string(i) + "]",
          "unknown format " + quote(f) + " (known: bvh, npz, smplx, glb, gltf, mp4)");
    if (std::find(out.begin(), out.end(), f) == out.end()) out.push_back(f);
  }
  return out;
}

// The JSON object of a request, key by key.
GenerateRequest read_json(const Json& j, const ServeLimits& limits) {
  if (!j.is_object()) throw HttpError(400, "request: expected a JSON object");
  GenerateRequest r;
  bool modality = false;
  for (const auto& [key, v] : j.items()) {
    if (key == "checkpoint") {
      r.checkpoint = string(v, key);
      if (!safe_name(r.checkpoint))
        bad(key, quote(r.checkpoint) + ": expected the name of a loaded model (GET /v1/models), not a path");
    } else if (key == "modality") {
      r.modality = string(v, key);
      modality = true;
      if (r.modality != "text" && r.modality != "music" && r.modality != "speech")
        bad(key, "expected text, music or speech, got " + quote(r.modality));
    } else if (key == "text") {
      r.text = string(v, key);
      if (static_cast<int64_t>(r.text.size()) > limits.max_text_bytes)
        throw HttpError(413,
                        "text: " + std::to_string(r.text.size()) + " bytes, over the limit of " +
                            std::to_string(limits.max_text_bytes) + " (limits.max_text_bytes)",
                        "max_text_bytes");
    } else if (key == "audio_base64") {
      try {
        r.audio = runtime::base64_decode(string(v, key));
      } catch (const UserError&) {
        bad(key, "not base64");
      }
    } else if (key == "seconds") {
      r.seconds = number(v, key);
      if (r.seconds < 0) bad(key, "expected a number >= 0");
      if (r.seconds > limits.max_seconds)
        throw HttpError(413,
                        "seconds: " + v.dump() + " is over the limit of " + fmt::format("{:g}", limits.max_seconds) +
                            " s (limits.max_seconds)",
                        "max_seconds");
    } else if (key == "seed") {
      r.seed = integer(v, key, 0, INT32_MAX);
    } else if (key == "num") {
      r.num = integer(v, key, 1, INT32_MAX);
      if (r.num > limits.max_samples)
        throw HttpError(413,
                        "num: " + std::to_string(r.num) + " samples, over the limit of " +
                            std::to_string(limits.max_samples) + " (limits.max_samples)",
                        "max_samples");
    } else if (key == "speaker") {
      r.speaker = integer(v, key, 0, 1 << 20);
    } else if (key == "sampling") {
      r.sampling = parse_sampling(v);
    } else if (key == "formats") {
      r.formats = read_formats(v);
    } else {
      const std::string near = config::closest_match(key, {"checkpoint", "modality", "text", "audio_base64", "seconds",
                                                           "seed", "num", "speaker", "sampling", "formats"});
      bad(key, "unknown key" + (near.empty() ? std::string() : " (did you mean " + quote(near) + "?)"));
    }
  }
  if (!modality) r.modality = r.audio.empty() ? "text" : "speech";
  return r;
}

}  // namespace

Json error_object(const HttpError& e) {
  Json j{{"error", std::string(e.what())}, {"status", e.status}};
  if (!e.limit.empty()) j["limit"] = e.limit;
  return j;
}

std::string error_json(const HttpError& e) {
  return error_object(e).dump(-1, ' ', false, Json::error_handler_t::replace);  // a message may quote a client's bytes
}

std::vector<FormPart> parse_multipart(const std::string& content_type, const std::string& body) {
  const std::string boundary = header_param(content_type, "boundary");
  if (boundary.empty() || boundary.size() > 200)
    throw HttpError(400, "multipart/form-data: the Content-Type has no boundary");
  const std::string dash = "--" + boundary;
  std::vector<FormPart> parts;
  size_t at = body.find(dash);
  if (at == std::string::npos) throw HttpError(400, "multipart/form-data: no part starts with the boundary");
  for (;;) {
    at += dash.size();
    if (body.compare(at, 2, "--") == 0) return parts;  // the closing boundary
    if (body.compare(at, 2, "\r\n") != 0) throw HttpError(400, "multipart/form-data: a boundary line is not ended");
    at += 2;
    const auto head_end = body.find("\r\n\r\n", at);
    if (head_end == std::string::npos) throw HttpError(400, "multipart/form-data: a part's headers are not ended");
    FormPart p;
    for (size_t line = at; line < head_end;) {
      auto eol = body.find("\r\n", line);
      if (eol == std::string::npos || eol > head_end) eol = head_end;
      const std::string h = body.substr(line, eol - line);
      const auto colon = h.find(':');
      if (colon != std::string::npos) {
        const std::string name = lower(trim(h.substr(0, colon))), value = trim(h.substr(colon + 1));
        if (name == "content-disposition") {
          p.name = header_param(value, "name");
          p.filename = header_param(value, "filename");
        } else if (name == "content-type") {
          p.content_type = value;
        }
      }
      line = eol + 2;
    }
    if (p.name.empty()) throw HttpError(400, "multipart/form-data: a part has no name (Content-Disposition)");
    const auto next = body.find("\r\n" + dash, head_end + 4);
    if (next == std::string::npos)
      throw HttpError(400, "multipart/form-data: part " + quote(p.name) + " does not end with the boundary");
    p.body = body.substr(head_end + 4, next - head_end - 4);
    parts.push_back(std::move(p));
    at = next + 2;
  }
}

GenerateRequest parse_generate_request(const std::string& content_type, const std::string& body,
                                       const ServeLimits& limits) {
  const std::string type = media_type(content_type);
  GenerateRequest r;
  if (type == "application/json") {
    Json j;
    try {
      j = config::parse_json(body, "request");
    } catch (const UserError& e) {
      throw HttpError(400, e.what());
    }
    r = read_json(j, limits);
  } else if (type == "multipart/form-data") {
    const auto parts = parse_multipart(content_type, body);
    const FormPart* json = nullptr;
    const FormPart* audio = nullptr;
    for (const auto& p : parts) {
      if (p.name == "request") json = &p;
      else if (p.name == "audio") audio = &p;
      else throw HttpError(400, "multipart/form-data: unknown field " + quote(p.name) + " (known: request, audio)");
    }
    Json j = Json::object();
    if (json) {
      try {
        j = config::parse_json(json->body, "request");
      } catch (const UserError& e) {
        throw HttpError(400, e.what());
      }
    }
    if (audio && j.is_object() && j.contains("audio_base64"))
      throw HttpError(400, "audio: given twice (the file field and audio_base64)");
    r = read_json(j, limits);
    if (audio) {
      r.audio = audio->body;
      if (!j.contains("modality")) r.modality = "speech";
    }
  } else {
    throw HttpError(415, "Content-Type " + quote(content_type) +
                             ": expected application/json or multipart/form-data (fields request, audio)");
  }
  if (r.modality == "text") {
    if (r.text.empty()) throw HttpError(400, "text: required for modality text (the caption)");
    if (!r.audio.empty()) throw HttpError(400, "audio: modality text takes no audio");
  } else {
    if (r.audio.empty())
      throw HttpError(400, "audio: required for modality " + r.modality + " (a wav, flac, ogg or mp3)");
    if (!r.text.empty()) throw HttpError(400, "text: modality " + r.modality + " takes no caption");
    r.audio_ext = sniff_audio(r.audio);
    if (r.audio_ext.empty()) throw HttpError(415, "audio: not a wav, flac, ogg or mp3 file (by its first bytes)");
  }
  return r;
}

std::string sniff_audio(const std::string& b) {
  if (b.size() >= 12 && b.compare(0, 4, "RIFF") == 0 && b.compare(8, 4, "WAVE") == 0) return ".wav";
  if (b.compare(0, 4, "fLaC") == 0) return ".flac";
  if (b.compare(0, 4, "OggS") == 0) return ".ogg";
  if (b.compare(0, 3, "ID3") == 0) return ".mp3";
  if (b.size() >= 2 && static_cast<unsigned char>(b[0]) == 0xff && (static_cast<unsigned char>(b[1]) & 0xe0) == 0xe0)
    return ".mp3";
  return "";
}

bool safe_name(const std::string& s) {
  if (s.empty() || s.size() > 128 || s[0] == '.') return false;
  return std::all_of(s.begin(), s.end(), [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-';
  });
}

const std::vector<std::pair<std::string, std::string>>& job_formats() {
  static const std::vector<std::pair<std::string, std::string>> f = {
      {"bvh", ".bvh"}, {"npz", ".npz"}, {"smplx", ".smplx.npz"}, {"glb", ".glb"}, {"gltf", ".gltf"}, {"mp4", ".mp4"}};
  return f;
}

}  // namespace ude2::serve
