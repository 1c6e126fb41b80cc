// A client of ude2-serve for C++ programs (the tests, the load benchmark, an engine's plug-in): HTTP requests on
// loopback or a LAN and the WebSocket stream (its frames decoded as docs/serve.md lays them out).
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "core/config.h"

namespace ude2::serve {

struct HttpAnswer {
  int status = 0;
  std::string body, content_type;
  Json json() const;  // the body as JSON (Json() when it is not)
};

using Headers = std::vector<std::pair<std::string, std::string>>;

// One request on its own connection. UserError naming host:port when it cannot connect.
HttpAnswer http_request(const std::string& host, int port, const std::string& method, const std::string& target,
                        const std::string& body = "", const Headers& headers = {});

// `bytes` as they are (a malformed request), then what the server answers until it closes (or `timeout_s`).
std::string raw_exchange(const std::string& host, int port, const std::string& bytes, double timeout_s = 10);

// One frame of the stream: index, root translation (metres) and per joint a local quaternion x, y, z, w.
struct StreamFrame {
  uint32_t index = 0;
  float translation[3] = {0, 0, 0};
  std::vector<float> quaternions;
  std::chrono::steady_clock::time_point received;
};

class StreamClient {
 public:
  // Connects and upgrades to WS `target` (default /v1/stream); UserError when the upgrade is refused (its answer in
  // the message).
  StreamClient(const std::string& host, int port, const std::string& token = "",
               const std::string& target = "/v1/stream");
  ~StreamClient();
  void send_text(const std::string& text);
  void send_binary(const std::string& bytes);
  void send_pcm(const int16_t* samples, size_t n);
  // The next message: a frame (binary) or a JSON text; nullopt once the server closed the stream. `joints` is taken
  // from the skeleton message.
  struct Message {
    bool binary = false;
    Json json;
    StreamFrame frame;
  };
  std::optional<Message> read();
  // The close code the server gave (0 while open).
  int close_code() const;
  void close();
  // Vanish: the socket shut without a WebSocket close.
  void drop();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace ude2::serve
