// ude2-serve's server: HTTP/1.1 and WebSocket on Boost.Beast, one thread per connection (bounded), the jobs of
// serve/jobs.h behind the REST routes, live streams on WebSocket, the page and three.js as static files.
//
// Routes (docs/serve.md): GET / (the page), /static/NAME, /vendor/three/...; GET /v1/health, GET /v1/models,
// POST /v1/generate, GET|DELETE /v1/jobs/{id}, GET /v1/jobs/{id}/files/{name}; WS /v1/stream.
// Every answer of the API is JSON; every refusal {"error", "status"[, "limit"]} with a 4xx or 503.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>

#include "serve/jobs.h"
#include "serve/request.h"

namespace ude2::serve {

struct ServerOptions {
  std::string host = "127.0.0.1";
  int port = 8080;        // 0: any free port (Server::port() says which)
  std::string token;      // "": no token (loopback only)
  std::string web_dir;    // index.html, app.js, ...
  std::string three_dir;  // three.js's npm package (build/, examples/jsm/)
  ServeLimits limits;
};

// True for 127.0.0.0/8, ::1 and "localhost".
bool is_loopback(const std::string& host);

// Counts of the streams, for /v1/health and the load test.
struct StreamCounts {
  int64_t open = 0, served = 0, refused = 0, frames = 0;
};

class Server {
 public:
  // Binds host:port now (UserError naming the address when it cannot); nothing is served until run().
  Server(ModelSet& models, JobQueue& jobs, ServerOptions options);
  ~Server();
  int port() const;
  // Serve until stop(), SIGTERM or SIGINT; then drain: no new connection, running jobs and streams get up to
  // limits.drain_timeout_s to end, idle connections are closed. Returns once every connection has ended.
  void run();
  // From any thread.
  void stop();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace ude2::serve
