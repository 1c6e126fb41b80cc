#include "serve/server.h"

#include <sys/socket.h>

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <csignal>
#include <cstring>
#include <filesystem>
#include <map>
#include <mutex>
#include <optional>
#include <thread>

#include <fmt/format.h>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "data/dataset.h"
#include "generator/synthesis.h"
#include "io/audio.h"
#include "motion/rotations.h"
#include "serve/beast.h"

namespace ude2::serve {

using Clock = std::chrono::steady_clock;
using Request = http::request<http::string_body>;
using Response = http::response<http::string_body>;

bool is_loopback(const std::string& host) {
  if (host == "localhost") return true;
  boost::system::error_code ec;
  const auto a = asio::ip::make_address(host, ec);
  return !ec && a.is_loopback();
}

namespace {

Response json_response(int status, const Json& body) {
  Response r{static_cast<http::status>(status), 11};
  r.set(http::field::content_type, "application/json");
  r.set(http::field::cache_control, "no-store");
  r.body() = body.dump(-1, ' ', false, Json::error_handler_t::replace) + "\n";  // bytes a client sent may be in it
  return r;
}

Response error_response(const HttpError& e) {
  Response r = json_response(e.status, error_object(e));
  if (e.status == 503) r.set(http::field::retry_after, "1");
  if (e.status == 401) r.set(http::field::www_authenticate, "Bearer");
  return r;
}

std::string content_type(const std::string& path) {
  static const std::vector<std::pair<std::string, std::string>> types = {{".html", "text/html; charset=utf-8"},
                                                                         {".js", "text/javascript; charset=utf-8"},
                                                                         {".css", "text/css; charset=utf-8"},
                                                                         {".json", "application/json"},
                                                                         {".bvh", "text/plain; charset=utf-8"},
                                                                         {".npz", "application/zip"},
                                                                         {".glb", "model/gltf-binary"},
                                                                         {".gltf", "model/gltf+json"},
                                                                         {".mp4", "video/mp4"},
                                                                         {".wav", "audio/wav"},
                                                                         {".flac", "audio/flac"},
                                                                         {".ogg", "audio/ogg"},
                                                                         {".mp3", "audio/mpeg"},
                                                                         {".png", "image/png"}};
  for (const auto& [ext, type] : types)
    if (path.size() >= ext.size() && path.compare(path.size() - ext.size(), ext.size(), ext) == 0) return type;
  return "application/octet-stream";
}

bool equal_in_constant_time(const std::string& a, const std::string& b) {
  unsigned char diff = a.size() == b.size() ? 0 : 1;
  for (size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i % std::max<size_t>(1, b.size())]);
  return diff == 0;
}

// The value of `key` in a query string ("a=1&token=x") or a Cookie header ("a=1; ude2_token=x"), "" if absent.
std::string find_pair(const std::string& text, const std::string& key, char separator) {
  size_t at = 0;
  while (at <= text.size()) {
    auto end = text.find(separator, at);
    if (end == std::string::npos) end = text.size();
    std::string pair = text.substr(at, end - at);
    pair.erase(0, pair.find_first_not_of(' '));
    if (pair.compare(0, key.size() + 1, key + "=") == 0) return pair.substr(key.size() + 1);
    at = end + 1;
  }
  return "";
}

// Path segments of a request target's path ("/v1/jobs/ab/files/x" -> v1, jobs, ab, files, x).
std::vector<std::string> segments(const std::string& path) {
  std::vector<std::string> out;
  size_t at = 1;
  while (at <= path.size()) {
    auto end = path.find('/', at);
    if (end == std::string::npos) end = path.size();
    out.push_back(path.substr(at, end - at));
    at = end + 1;
  }
  return out;
}

// A rest-pose skeleton, in metres, as the stream's first message says it.
Json skeleton_message(const Skeleton& s, double fps) {
  const auto off = (s.offsets.to(torch::kDouble) * s.metres_per_unit).contiguous();
  Json offsets = Json::array();
  for (int64_t j = 0; j < s.num_joints(); ++j)
    offsets.push_back({off[j][0].item<double>(), off[j][1].item<double>(), off[j][2].item<double>()});
  return {{"type", "skeleton"},   {"name", s.name},     {"joints", s.joints},
          {"parents", s.parents}, {"offsets", offsets}, {"fps", fps},
          {"rotation", "xyzw"},   {"units", "metres"},  {"frame_bytes", 16 + 16 * s.num_joints()}};
}

// One frame's binary message: u32 index, f32 root translation (metres), f32 x, y, z, w per joint (little endian).
std::string frame_message(uint32_t index, const float* translation, const float* wxyz, int64_t joints,
                          double metres_per_unit) {
  std::string out(16 + 16 * joints, '\0');
  char* p = out.data();
  std::memcpy(p, &index, 4);
  for (int k = 0; k < 3; ++k) {
    const float v = static_cast<float>(translation[k] * metres_per_unit);
    std::memcpy(p + 4 + 4 * k, &v, 4);
  }
  for (int64_t j = 0; j < joints; ++j) {
    const float q[4] = {wxyz[4 * j + 1], wxyz[4 * j + 2], wxyz[4 * j + 3], wxyz[4 * j]};
    std::memcpy(p + 16 + 16 * j, q, 16);
  }
  return out;
}

// Close after the answer without resetting it: stop sending, then read what the client still sends (bounded).
void linger_close(tcp::socket& sock) {
  boost::system::error_code ec;
  sock.shutdown(tcp::socket::shutdown_send, ec);
  sock.non_blocking(true, ec);
  char sink[4096];
  const auto until = Clock::now() + std::chrono::milliseconds(500);
  while (Clock::now() < until) {
    sock.read_some(asio::buffer(sink), ec);
    if (ec == asio::error::would_block) {
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
      continue;
    }
    if (ec) break;
  }
  sock.close(ec);
}

}  // namespace

struct Server::Impl {
  ModelSet& models;
  JobQueue& jobs;
  ServerOptions o;
  asio::io_context ioc;
  tcp::acceptor acceptor{ioc};
  asio::signal_set signals{ioc};
  Clock::time_point started = Clock::now();
  std::atomic<bool> draining{false};

  // Open connections by socket, each with the deadline of the read it waits in (the reaper shuts a socket down
  // when its deadline passes: Asio's blocking reads ignore SO_RCVTIMEO).
  struct Open {
    int64_t id = 0;  // which connection: a closed socket's number is soon another's
    Clock::time_point deadline = Clock::time_point::max();
    bool timed_out = false, stream = false;
  };
  int64_t connections = 0;  // accepted so far (the ids)
  std::mutex mutex;
  std::condition_variable changed;
  std::map<int, Open> open;
  int64_t refusing = 0;  // threads answering a 503 to connections over the limit
  StreamCounts streams;

  Impl(ModelSet& m, JobQueue& j, ServerOptions opt) : models(m), jobs(j), o(std::move(opt)) {}

  void arm(int fd, double seconds) {
    std::lock_guard<std::mutex> lock(mutex);
    auto& e = open[fd];
    e.deadline = Clock::now() + std::chrono::microseconds(static_cast<int64_t>(seconds * 1e6));
  }
  bool disarm(int fd) {  // true when the read was cut by its deadline
    std::lock_guard<std::mutex> lock(mutex);
    auto& e = open[fd];
    e.deadline = Clock::time_point::max();
    return e.timed_out;
  }
  void reap() {
    std::unique_lock<std::mutex> lock(mutex);
    while (!stopped) {
      changed.wait_for(lock, std::chrono::milliseconds(100));
      const auto now = Clock::now();
      for (auto& [fd, e] : open)
        if (!e.timed_out && now >= e.deadline) {
          e.timed_out = true;
          ::shutdown(fd, SHUT_RD);  // the read ends; the 408 can still be written
        }
    }
  }
  bool stopped = false;

  void accept();
  void session(tcp::socket sock);
  void refuse(tcp::socket sock);
  Response handle(const Request& req);
  void authorize(const Request& req, const std::string& path, const std::string& query, bool& set_cookie) const;
  // A file, whole or the one byte range `range` asks for (the Range header; "" for all of it).
  Response file_response(const std::string& path, bool attachment, const std::string& range = "") const;
  void stream(tcp::socket sock, Request req);
  Json health();
  void begin_drain();
};

// ---- connections

void Server::Impl::accept() {
  acceptor.async_accept([this](boost::system::error_code ec, tcp::socket sock) {
    if (ec) return;  // closed: draining
    bool over = false;
    {
      std::lock_guard<std::mutex> lock(mutex);
      if (static_cast<int64_t>(open.size()) >= o.limits.max_connections) {
        over = true;
        if (refusing >= o.limits.max_connections) {
          sock.close(ec);  // a flood beyond twice the limit: closed unanswered
          accept();
          return;
        }
        ++refusing;
      } else {
        open[sock.native_handle()] = Open{++connections};
      }
    }
    // A connection's thread ends with its connection; nothing it throws may end the server.
    std::thread([this, over, s = std::move(sock)]() mutable {
      try {
        if (over) refuse(std::move(s));
        else session(std::move(s));
      } catch (const std::exception& e) {
        log::error("serve", "a connection ended on an internal error: {}", e.what());
      }
    }).detach();
    accept();
  });
}

void Server::Impl::refuse(tcp::socket sock) {
  Response r = error_response(HttpError(
      503, fmt::format("{} connections are open, the limit (limits.max_connections)", o.limits.max_connections),
      "max_connections"));
  r.keep_alive(false);
  r.prepare_payload();
  boost::system::error_code ec;
  http::write(sock, r, ec);
  linger_close(sock);
  std::lock_guard<std::mutex> lock(mutex);
  --refusing;
  changed.notify_all();
}

void Server::Impl::session(tcp::socket sock) {
  const int fd = sock.native_handle();
  // Frames are small messages written one after another: without TCP_NODELAY, Nagle's algorithm holds each behind
  // the ACK of the one before (40 ms of delayed ACK on Linux), which showed as 42 ms on the stream's p95.
  boost::system::error_code nodelay;
  sock.set_option(tcp::no_delay(true), nodelay);
  struct Release {
    Impl& s;
    int fd;
    int64_t id;
    ~Release() {  // the socket may be closed (and its number taken) already: erase only this connection's entry
      std::lock_guard<std::mutex> lock(s.mutex);
      const auto it = s.open.find(fd);
      if (it != s.open.end() && it->second.id == id) s.open.erase(it);
      s.changed.notify_all();
    }
  } release{*this, fd, [&] {
              std::lock_guard<std::mutex> lock(mutex);
              return open[fd].id;
            }()};
  beast::flat_buffer buffer;
  for (;;) {
    http::request_parser<http::string_body> parser;
    parser.header_limit(16 * 1024);
    parser.body_limit(static_cast<std::uint64_t>(o.limits.max_body_bytes));
    beast::error_code ec;
    arm(fd, o.limits.read_timeout_s);
    http::read(sock, buffer, parser, ec);
    const bool timed_out = disarm(fd);
    if (!timed_out && (ec == http::error::end_of_stream || ec == asio::error::eof ||
                       ec == asio::error::connection_reset || ec == asio::error::broken_pipe))
      break;
    std::optional<HttpError> refusal;
    if (timed_out)
      refusal = HttpError(408,
                          fmt::format("the request was not received within {:g} s (limits.read_timeout_s)",
                                      o.limits.read_timeout_s),
                          "read_timeout_s");
    else if (ec == http::error::body_limit)
      refusal =
          HttpError(413,
                    fmt::format("the request body is over {} bytes (limits.max_body_bytes)", o.limits.max_body_bytes),
                    "max_body_bytes");
    else if (ec == http::error::header_limit)
      refusal = HttpError(431, "the request's headers are over 16384 bytes", "header_bytes");
    else if (ec) refusal = HttpError(400, "not an HTTP/1.1 request: " + ec.message());
    if (refusal) {
      {  // a timed-out client may still read its 408
        Response r = error_response(*refusal);
        r.keep_alive(false);
        r.prepare_payload();
        http::write(sock, r, ec);
      }
      break;
    }
    Request req = parser.release();
    if (websocket::is_upgrade(req)) {
      stream(std::move(sock), std::move(req));
      return;
    }
    Response res = handle(req);
    res.keep_alive(req.keep_alive() && !draining);
    res.prepare_payload();
    http::write(sock, res, ec);
    if (ec || !res.keep_alive()) break;
  }
  linger_close(sock);
}

// ---- routes

void Server::Impl::authorize(const Request& req, const std::string& path, const std::string& query,
                             bool& set_cookie) const {
  if (o.token.empty()) return;
  const auto auth = req.find(http::field::authorization);
  if (auth != req.end()) {
    const std::string v(auth->value());
    if (v.compare(0, 7, "Bearer ") == 0 && equal_in_constant_time(v.substr(7), o.token)) return;
    throw HttpError(401, "Authorization: the bearer token is wrong", "token");
  }
  const auto cookie = req.find(http::field::cookie);
  if (cookie != req.end() &&
      equal_in_constant_time(find_pair(std::string(cookie->value()), "ude2_token", ';'), o.token))
    return;
  if (path == "/" && equal_in_constant_time(find_pair(query, "token", '&'), o.token)) {
    set_cookie = true;  // the page's own requests then carry the cookie
    return;
  }
  throw HttpError(401, "a bearer token is required (Authorization: Bearer TOKEN, or open /?token=TOKEN)", "token");
}

Response Server::Impl::file_response(const std::string& path, bool attachment, const std::string& range) const {
  if (!fs::exists(path) || fs::is_directory(path)) throw HttpError(404, "not found");
  Response r{http::status::ok, 11};
  r.set(http::field::content_type, content_type(path));
  r.set(http::field::accept_ranges, "bytes");
  if (attachment)
    r.set(http::field::content_disposition,
          "attachment; filename=\"" + std::filesystem::path(path).filename().string() + "\"");
  std::string body = fs::read_file(path);
  // One byte range (bytes=A-B, A-, -N), as <audio> and <video> ask when they seek.
  if (range.rfind("bytes=", 0) == 0 && range.find(',') == std::string::npos) {
    const std::string spec = range.substr(6);
    const auto dash = spec.find('-');
    const auto digits = [](const std::string& v) {
      return !v.empty() && v.size() < 16 && v.find_first_not_of("0123456789") == std::string::npos;
    };
    const std::string a = dash == std::string::npos ? "" : spec.substr(0, dash),
                      b = dash == std::string::npos ? "" : spec.substr(dash + 1);
    const auto size = static_cast<int64_t>(body.size());
    int64_t first = -1, last = size - 1;
    if (digits(a)) {
      first = static_cast<int64_t>(std::stoll(a));
      if (digits(b)) last = std::min<int64_t>(last, std::stoll(b));
      else if (!b.empty()) first = -1;
    } else if (a.empty() && digits(b)) {
      first = std::max<int64_t>(0, size - static_cast<int64_t>(std::stoll(b)));
    }
    if (first < 0 || first > last) {
      r.result(http::status::range_not_satisfiable);
      r.set(http::field::content_range, "bytes */" + std::to_string(size));
      r.body().clear();
      return r;
    }
    r.result(http::status::partial_content);
    r.set(http::field::content_range, fmt::format("bytes {}-{}/{}", first, last, size));
    body = body.substr(static_cast<size_t>(first), static_cast<size_t>(last - first + 1));
  }
  r.body() = std::move(body);
  return r;
}

Json Server::Impl::health() {
  const auto c = jobs.counts();
  std::lock_guard<std::mutex> lock(mutex);
  return {
      {"status", draining ? "draining" : "ok"},
      {"models", models.size()},
      {"uptime_s", std::chrono::duration<double>(Clock::now() - started).count()},
      {"connections", open.size()},
      {"jobs",
       {{"queued", c.queued},
        {"running", c.running},
        {"done", c.done},
        {"failed", c.failed},
        {"cancelled", c.cancelled},
        {"submitted", c.submitted},
        {"refused", c.refused}}},
      {"streams",
       {{"open", streams.open}, {"served", streams.served}, {"refused", streams.refused}, {"frames", streams.frames}}},
      {"limits", config::to_json(o.limits)}};
}

Response Server::Impl::handle(const Request& req) {
  const std::string target(req.target());
  const auto q = target.find('?');
  const std::string path = target.substr(0, q), query = q == std::string::npos ? "" : target.substr(q + 1);
  const auto method = req.method();
  auto only = [&](std::initializer_list<http::verb> allowed) {
    if (std::find(allowed.begin(), allowed.end(), method) == allowed.end())
      throw HttpError(405, std::string(req.method_string()) + " " + path + ": method not allowed");
  };
  try {
    bool set_cookie = false;
    authorize(req, path, query, set_cookie);
    const auto seg = segments(path);
    Response r;
    if (path == "/" || path == "/index.html") {
      only({http::verb::get, http::verb::head});
      r = file_response(fs::join(o.web_dir, "index.html"), false);
      if (set_cookie) r.set(http::field::set_cookie, "ude2_token=" + o.token + "; Path=/; HttpOnly; SameSite=Strict");
    } else if (seg.size() == 2 && seg[0] == "static") {
      only({http::verb::get, http::verb::head});
      if (!safe_name(seg[1])) throw HttpError(404, "not found");
      r = file_response(fs::join(o.web_dir, seg[1]), false);
    } else if (seg.size() >= 4 && seg[0] == "vendor" && seg[1] == "three") {
      only({http::verb::get, http::verb::head});
      // three.js's ES modules only: build/*.js and examples/jsm/**/*.js, no segment that climbs.
      const bool build = seg[2] == "build" && seg.size() == 4;
      const bool jsm = seg.size() >= 5 && seg[2] == "examples" && seg[3] == "jsm";
      bool ok = (build || jsm) && seg.back().size() > 3 && seg.back().compare(seg.back().size() - 3, 3, ".js") == 0;
      for (size_t i = 2; i < seg.size(); ++i) ok = ok && safe_name(seg[i]);
      if (!ok) throw HttpError(404, "not found");
      r = file_response(o.three_dir + path.substr(std::string("/vendor/three").size()), false);
      r.set(http::field::cache_control, "max-age=3600");
    } else if (path == "/v1/health") {
      only({http::verb::get});
      return json_response(200, health());
    } else if (path == "/v1/models") {
      only({http::verb::get});
      return json_response(200, models.describe());
    } else if (path == "/v1/generate") {
      only({http::verb::post});
      if (draining) throw HttpError(503, "the server is shutting down", "draining");
      auto request = parse_generate_request(std::string(req[http::field::content_type]), req.body(), o.limits);
      return json_response(202, jobs.submit(std::move(request)));
    } else if (seg.size() == 3 && seg[0] == "v1" && seg[1] == "jobs") {
      only({http::verb::get, http::verb::delete_});
      if (!safe_name(seg[2])) throw HttpError(404, "job " + quote(seg[2]) + ": unknown or expired");
      return json_response(200, method == http::verb::get ? jobs.status(seg[2]) : jobs.cancel(seg[2]));
    } else if (seg.size() == 5 && seg[0] == "v1" && seg[1] == "jobs" && seg[3] == "files") {
      only({http::verb::get, http::verb::head});
      if (!safe_name(seg[2]) || !safe_name(seg[4])) throw HttpError(404, "not found");
      r = file_response(jobs.file(seg[2], seg[4]), true, std::string(req[http::field::range]));
    } else if (path == "/v1/stream") {
      throw HttpError(426, "/v1/stream: a WebSocket (Connection: Upgrade, Upgrade: websocket)");
    } else {
      throw HttpError(404,
                      path + ": no such route (GET /v1/models, POST /v1/generate, GET /v1/jobs/ID, WS /v1/stream)");
    }
    if (method == http::verb::head) r.body().clear();
    return r;
  } catch (const HttpError& e) {
    return error_response(e);
  } catch (const UserError& e) {
    return error_response(HttpError(400, e.what()));
  } catch (const std::exception& e) {
    log::error("serve", "{} {}: {}", std::string(req.method_string()), path, e.what());
    return error_response(HttpError(500, std::string("internal error: ") + e.what()));
  }
}

// ---- the stream

void Server::Impl::stream(tcp::socket sock, Request req) {
  runtime::use_threads_here();
  const int fd = sock.native_handle();
  websocket::stream<tcp::socket> ws(std::move(sock));
  beast::error_code ec;
  {
    const std::string target(req.target());
    const auto q = target.find('?');
    bool cookie = false;
    try {
      if (target.substr(0, q) != "/v1/stream")
        throw HttpError(404, target.substr(0, q) + ": no WebSocket here (/v1/stream)");
      authorize(req, target.substr(0, q), q == std::string::npos ? "" : target.substr(q + 1), cookie);
      // What Beast's accept would refuse with a plain-text answer, refused here as JSON.
      if (req.method() != http::verb::get) throw HttpError(405, "/v1/stream: the upgrade is a GET");
      if (req[http::field::sec_websocket_version] != "13")
        throw HttpError(426, "/v1/stream: Sec-WebSocket-Version must be 13");
      if (req[http::field::sec_websocket_key].size() != 24)
        throw HttpError(400, "/v1/stream: Sec-WebSocket-Key must be 16 bytes in base64");
    } catch (const HttpError& e) {
      Response r = error_response(e);
      r.keep_alive(false);
      r.prepare_payload();
      http::write(ws.next_layer(), r, ec);
      linger_close(ws.next_layer());
      return;
    }
  }
  ws.read_message_max(static_cast<std::uint64_t>(o.limits.max_message_bytes));
  ws.accept(req, ec);
  if (ec) return;
  auto send_json = [&](const Json& j) {
    ws.text(true);
    ws.write(asio::buffer(j.dump(-1, ' ', false, Json::error_handler_t::replace)), ec);
    return !ec;
  };
  auto fail = [&](const HttpError& e, websocket::close_code code) {
    Json j = error_object(e);
    j["type"] = "error";
    send_json(j);
    ws.close(code, ec);
  };
  beast::flat_buffer buffer;
  auto read = [&] {
    buffer.clear();
    arm(fd, o.limits.read_timeout_s);
    ws.read(buffer, ec);
    return !disarm(fd) && !ec;
  };
  if (!read()) return;
  try {
    if (!ws.got_text()) throw HttpError(400, "the first message must be the JSON {\"type\": \"start\", ...}");
    const Json start = [&] {
      try {
        return config::parse_json(beast::buffers_to_string(buffer.data()), "start");
      } catch (const UserError& e) {
        throw HttpError(400, e.what());
      }
    }();
    if (!start.is_object() || start.value("type", "") != "start")
      throw HttpError(400, "the first message must be the JSON {\"type\": \"start\", ...}");
    GenerateRequest r;
    int64_t stream_tokens = 2;
    for (const auto& [key, v] : start.items()) {
      if (key == "type") continue;
      if (key == "checkpoint" && v.is_string() && safe_name(v.get<std::string>())) r.checkpoint = v.get<std::string>();
      else if (key == "modality" && v.is_string()) r.modality = v.get<std::string>();
      else if (key == "speaker" && v.is_number_integer()) r.speaker = v.get<int64_t>();
      else if (key == "seed" && v.is_number_integer() && v.get<int64_t>() >= 0) r.seed = v.get<int64_t>();
      else if (key == "stream_tokens" && v.is_number_integer() && v.get<int64_t>() >= 0)
        stream_tokens = v.get<int64_t>();
      else if (key == "sampling") r.sampling = parse_sampling(v);
      else throw HttpError(400, "start: " + key + ": unknown key or a bad value (" + v.dump().substr(0, 80) + ")");
    }
    if (r.modality != "music" && r.modality != "speech")
      throw HttpError(400, "start: modality: expected music or speech (a stream is audio)");
    auto& m = models.find(r.checkpoint);
    m.require(r.modality);
    Condition base;
    base.domain = parse_domain(r.modality, "modality");
    base.speaker = m.speaker(r.modality, r.speaker);
    auto options = request_options(m, r.sampling, r.seed, 1, 0);
    if (options.schedule == "official")
      throw HttpError(400, "start: the official schedule re-encodes a whole window per token and has no stream form "
                           "(the checkpoint's sample.schedule; ask for \"sampling\": {\"schedule\": \"windows\"})");
    const int64_t per_window = options.window_frames / std::max<int64_t>(1, m.model.frames_per_token);
    if (stream_tokens >= per_window)
      throw HttpError(400, fmt::format("start: stream_tokens {}: must be below the {} tokens of a window",
                                       stream_tokens, per_window));
    if (stream_tokens > 0) {
      options.step_tokens = stream_tokens;
      options.context_tokens = per_window - stream_tokens;
    }
    // A slot among limits.max_streams.
    std::optional<HttpError> full;
    {
      std::lock_guard<std::mutex> lock(mutex);
      if (draining) {
        full = HttpError(503, "the server is shutting down", "draining");
      } else if (streams.open >= o.limits.max_streams) {
        full = HttpError(503,
                         fmt::format("{} streams are open, the limit (limits.max_streams); try again later",
                                     o.limits.max_streams),
                         "max_streams");
      }
      if (full) {
        ++streams.refused;
      } else {
        ++streams.open;
        open[fd].stream = true;
      }
    }
    if (full) {
      fail(*full, websocket::close_code::try_again_later);
      return;
    }
    struct Slot {
      Impl& s;
      ~Slot() {
        std::lock_guard<std::mutex> lock(s.mutex);
        --s.streams.open;
        ++s.streams.served;
        s.changed.notify_all();
      }
    } slot{*this};
    const Skeleton& skeleton = m.skeleton(r.modality);
    std::unique_ptr<generator::StreamingSynthesis> synth;
    {
      const auto held = m.lock.stream();
      synth = std::make_unique<generator::StreamingSynthesis>(m.model, base, r.modality, options);
    }
    if (!send_json(skeleton_message(skeleton, m.model.fps))) return;
    generator::ArrivalLog arrivals;
    std::vector<double> latency;
    int64_t windows = 0, sent = 0;
    double compute_s = 0;
    const int64_t max_samples = static_cast<int64_t>(o.limits.stream_max_seconds * io::kAudioRate);
    auto emit = [&](const std::vector<MotionClip>& chunks, double compute_ms) {
      for (const auto& c : chunks) {
        const auto q = axis_angle_to_quaternion(c.rotations.to(torch::kFloat)).contiguous();
        const auto t = c.root_translation.to(torch::kFloat).contiguous();
        const int64_t joints = c.skeleton.num_joints(), begin = sent;
        std::vector<double> window_latency;
        for (int64_t f = 0; f < c.num_frames(); ++f, ++sent) {
          ws.binary(true);
          ws.write(asio::buffer(frame_message(static_cast<uint32_t>(sent), t.data_ptr<float>() + 3 * f,
                                              q.data_ptr<float>() + 4 * joints * f, joints,
                                              c.skeleton.metres_per_unit)),
                   ec);
          if (ec) return false;
          const int64_t s = std::min(synth->sample_of_frame(sent), synth->samples() - 1);
          window_latency.push_back(arrivals.latency_ms(s, Clock::now()));
        }
        latency.insert(latency.end(), window_latency.begin(), window_latency.end());
        if (!send_json({{"type", "window"},
                        {"window", windows++},
                        {"begin", begin},
                        {"end", sent},
                        {"compute_ms", compute_ms},
                        {"latency_ms",
                         {{"median", generator::nearest_rank(window_latency, 0.5)},
                          {"max", generator::nearest_rank(window_latency, 1.0)}}}}))
          return false;
      }
      return true;
    };
    std::vector<float> pcm;
    for (;;) {
      if (!read()) return;  // the client went away or stayed silent past limits.read_timeout_s: the slot is freed
      if (ws.got_text()) {
        const std::string text = beast::buffers_to_string(buffer.data());
        Json j;
        try {
          j = config::parse_json(text, "message");
        } catch (const UserError&) {
        }
        if (j.is_object() && j.value("type", "") == "end") break;
        if (j.is_object() && j.value("type", "") == "switch") {
          // A timeline as it is recorded: the signal changes from this moment's audio on (docs/compose.md).
          std::string modality;
          int64_t speaker = -1;
          std::optional<HttpError> bad;
          for (const auto& [key, v] : j.items()) {
            if (key == "type") continue;
            if (key == "modality" && v.is_string()) modality = v.get<std::string>();
            else if (key == "speaker" && v.is_number_integer()) speaker = v.get<int64_t>();
            else
              bad = HttpError(400, "switch: " + key + ": unknown key or a bad value (" + v.dump().substr(0, 80) + ")");
          }
          if (!bad && modality != "music" && modality != "speech")
            bad = HttpError(400, "switch: modality: expected music or speech (a stream is audio)");
          std::vector<MotionClip> chunks;
          const auto t0 = Clock::now();
          if (!bad) {
            try {
              m.require(modality);
              Condition next;
              next.domain = parse_domain(modality, "modality");
              next.speaker = m.speaker(modality, speaker);
              const auto held = m.lock.stream();
              torch::NoGradGuard no_grad;
              chunks = synth->switch_signal(next, modality);
            } catch (const HttpError& e) {
              bad = e;
            } catch (const UserError& e) {
              bad = HttpError(400, std::string("switch: ") + e.what());
            }
          }
          if (bad) {
            fail(*bad, websocket::close_code::policy_error);
            return;
          }
          const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
          compute_s += ms / 1000;
          if (!emit(chunks, ms)) return;
          if (!send_json({{"type", "switched"}, {"modality", modality}, {"frame", sent}})) return;
          continue;
        }
        fail(HttpError(400, "a text message that is not {\"type\": \"end\"} or {\"type\": \"switch\", ...}: "
                            "expected binary PCM16 (16 kHz mono, little endian), {\"type\": \"switch\", "
                            "\"modality\": ...} or {\"type\": \"end\"}"),
             websocket::close_code::unknown_data);
        return;
      }
      const auto bytes = buffer.size();
      if (bytes % 2 != 0) {
        fail(HttpError(400, fmt::format("a binary message of {} bytes: PCM16 samples are 2 bytes each", bytes)),
             websocket::close_code::unknown_data);
        return;
      }
      if (synth->samples() + static_cast<int64_t>(bytes / 2) > max_samples) {
        fail(HttpError(413,
                       fmt::format("the stream's audio is over {:g} s (limits.stream_max_seconds)",
                                   o.limits.stream_max_seconds),
                       "stream_max_seconds"),
             websocket::close_code::too_big);
        return;
      }
      pcm.resize(bytes / 2);
      const auto* p = static_cast<const unsigned char*>(buffer.data().data());
      for (size_t i = 0; i < pcm.size(); ++i)
        pcm[i] = static_cast<float>(static_cast<int16_t>(p[2 * i] | (p[2 * i + 1] << 8))) / 32768.0f;
      arrivals.arrived(synth->samples() + static_cast<int64_t>(pcm.size()), Clock::now());
      const auto t0 = Clock::now();
      std::vector<MotionClip> chunks;
      {
        const auto held = m.lock.stream();
        torch::NoGradGuard no_grad;
        chunks = synth->push(pcm.data(), static_cast<int64_t>(pcm.size()));
      }
      const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
      compute_s += ms / 1000;
      if (!emit(chunks, ms)) return;
    }
    const auto t0 = Clock::now();
    std::vector<MotionClip> chunks;
    {
      const auto held = m.lock.stream();
      torch::NoGradGuard no_grad;
      chunks = synth->finish();
    }
    const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    compute_s += ms / 1000;
    if (!emit(chunks, ms)) return;
    const double audio_s = synth->samples() / static_cast<double>(io::kAudioRate);
    {
      std::lock_guard<std::mutex> lock(mutex);
      streams.frames += sent;
    }
    send_json({{"type", "end"},
               {"frames", sent},
               {"windows", windows},
               {"audio_s", audio_s},
               {"compute_s", compute_s},
               {"rtf", compute_s > 0 ? audio_s / compute_s : 0.0},
               {"latency_ms",
                {{"median", generator::nearest_rank(latency, 0.5)},
                 {"p95", generator::nearest_rank(latency, 0.95)},
                 {"max", generator::nearest_rank(latency, 1.0)}}}});
    ws.close(websocket::close_code::normal, ec);
  } catch (const HttpError& e) {
    fail(e, websocket::close_code::policy_error);
  } catch (const UserError& e) {
    fail(HttpError(400, e.what()), websocket::close_code::policy_error);
  } catch (const std::exception& e) {
    log::error("serve", "stream: {}", e.what());
    fail(HttpError(500, std::string("internal error: ") + e.what()), websocket::close_code::internal_error);
  }
}

// ---- the server

void Server::Impl::begin_drain() {
  if (draining.exchange(true)) return;
  boost::system::error_code ec;
  acceptor.close(ec);
  signals.cancel(ec);
}

Server::Server(ModelSet& models, JobQueue& jobs, ServerOptions options)
    : impl_(std::make_unique<Impl>(models, jobs, std::move(options))) {
  auto& s = *impl_;
  boost::system::error_code ec;
  const auto address = asio::ip::make_address(s.o.host == "localhost" ? "127.0.0.1" : s.o.host, ec);
  if (ec) throw UserError("--listen " + s.o.host + ": not an IP address");
  const tcp::endpoint endpoint(address, static_cast<unsigned short>(s.o.port));
  s.acceptor.open(endpoint.protocol(), ec);
  if (!ec) s.acceptor.set_option(tcp::acceptor::reuse_address(true), ec);
  if (!ec) s.acceptor.bind(endpoint, ec);
  if (!ec) s.acceptor.listen(asio::socket_base::max_listen_connections, ec);
  if (ec) throw UserError(fmt::format("--listen {}:{}: {}", s.o.host, s.o.port, ec.message()));
}

Server::~Server() = default;

int Server::port() const { return impl_->acceptor.local_endpoint().port(); }

void Server::stop() {
  asio::post(impl_->ioc, [this] { impl_->begin_drain(); });
}

void Server::run() {
  auto& s = *impl_;
  s.signals.add(SIGTERM);
  s.signals.add(SIGINT);
  s.signals.async_wait([&](boost::system::error_code ec, int signal) {
    if (ec) return;
    log::warn("serve", "signal {}: draining (jobs and streams get {:g} s)", signal, s.o.limits.drain_timeout_s);
    s.begin_drain();
  });
  std::thread reaper([&] { s.reap(); });
  s.accept();
  s.ioc.run();
  // Draining: no new connection; the jobs and streams get limits.drain_timeout_s, idle connections end now.
  const auto until = Clock::now() + std::chrono::microseconds(static_cast<int64_t>(s.o.limits.drain_timeout_s * 1e6));
  s.jobs.drain(s.o.limits.drain_timeout_s);
  std::unique_lock<std::mutex> lock(s.mutex);
  for (;;) {
    for (auto& [fd, e] : s.open)
      if (!e.stream && e.deadline != Clock::time_point::max()) ::shutdown(fd, SHUT_RDWR);  // idle, between requests
    if ((s.streams.open == 0 && s.open.empty() && s.refusing == 0) || Clock::now() >= until) break;
    s.changed.wait_for(lock, std::chrono::milliseconds(50));
  }
  for (auto& [fd, e] : s.open) ::shutdown(fd, SHUT_RDWR);  // past the drain time: cut
  s.changed.wait_for(lock, std::chrono::seconds(5), [&] { return s.open.empty() && s.refusing == 0; });
  s.stopped = true;
  s.changed.notify_all();
  lock.unlock();
  reaper.join();
}

}  // namespace ude2::serve
