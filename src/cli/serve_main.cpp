// ude2-serve: the trained generators behind HTTP and WebSocket on loopback (or, with --token, any address): jobs
// that write BVH / npz / SMPL-X / glTF / mp4, a live stream from a microphone, and the page that drives both
// (docs/serve.md).
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <iostream>

#include <fmt/format.h>

#include "cli/common.h"
#include "core/config.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "serve/jobs.h"
#include "serve/server.h"

namespace {

struct ServeConfig {
  ude2::serve::ServeLimits limits;
};

template <class V>
void describe(V& v, ServeConfig& c) {
  v.section("limits", c.limits);
}

// The folder the program lives in (/proc/self/exe's).
std::string program_dir() {
  std::error_code ec;
  const auto exe = std::filesystem::read_symlink("/proc/self/exe", ec);
  return ec ? std::string(".") : exe.parent_path().string();
}

// The first of `candidates` that holds `probe`, else the first candidate.
std::string first_with(const std::vector<std::string>& candidates, const std::string& probe) {
  for (const auto& c : candidates)
    if (ude2::fs::exists(ude2::fs::join(c, probe))) return c;
  return candidates.front();
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"ude2-serve: generate motion over HTTP and stream it over WebSocket, with a page for the browser."};
  std::vector<std::string> checkpoints, sets;
  std::string listen = "127.0.0.1:8080", token, config, work_dir, web_dir, three_dir, log_level = "info";
  int64_t threads = 0;
  app.add_option("--checkpoint", checkpoints,
                 "a generator run or checkpoint directory, as DIR or NAME=DIR (repeat for several; requests choose "
                 "among them by name)")
      ->required();
  app.add_option("--listen", listen,
                 "HOST:PORT (default 127.0.0.1:8080; port 0: any free one, printed); an address other than loopback "
                 "needs --token");
  app.add_option("--token", token,
                 "a bearer token every request and the WebSocket upgrade must carry (Authorization: Bearer T; the "
                 "page: open /?token=T); default: $UDE2_SERVE_TOKEN");
  app.add_option("--config", config, "a JSON file with a \"limits\" section (configs/serve/default.json)");
  app.add_option("--set", sets, "limits.KEY=VALUE over --config (repeatable)");
  app.add_option("--work-dir", work_dir,
                 "where the jobs' files go (default: a fresh folder under /tmp, removed at exit)");
  app.add_option("--web", web_dir, "the page's files (default: the installed share/ude2/web, else the source's web/)");
  app.add_option("--three", three_dir,
                 "three.js's npm package folder (default: WEB/vendor/three, else tests/web/node_modules/three)");
  app.add_option("--threads", threads, "intra-op threads (default 0: all cores)")->check(CLI::NonNegativeNumber);
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error");
  return ude2::cli::run_main(app, argc, argv, [&] {
    using namespace ude2;
    log::init(log_level);
    if (token.empty() && std::getenv("UDE2_SERVE_TOKEN")) token = std::getenv("UDE2_SERVE_TOKEN");
    serve::ServerOptions o;
    const auto colon = listen.rfind(':');
    if (colon == std::string::npos || colon == 0) throw UserError("--listen " + listen + ": expected HOST:PORT");
    o.host = listen.substr(0, colon);
    if (o.host.size() > 2 && o.host.front() == '[' && o.host.back() == ']')
      o.host = o.host.substr(1, o.host.size() - 2);
    const std::string port = listen.substr(colon + 1);
    if (port.empty() || port.size() > 5 || port.find_first_not_of("0123456789") != std::string::npos ||
        std::stoi(port) > 65535)
      throw UserError("--listen " + listen + ": the port must be a number in [0, 65535]");
    o.port = std::stoi(port);
    if (!serve::is_loopback(o.host) && token.empty())
      throw UserError("--listen " + listen +
                      ": not a loopback address; serving other machines needs --token (a bearer token on every "
                      "request)");
    o.token = token;
    config::Document doc = config.empty() ? config::from_string("{}", "--config") : config::load(config);
    for (const auto& s : sets) config::apply_override(doc, s);
    o.limits = config::parse<ServeConfig>(doc).limits;
    const std::string here = program_dir();
    if (web_dir.empty())
      web_dir = first_with({fs::join(here, "../share/ude2/web"), std::string(UDE2_SOURCE_DIR) + "/web"}, "index.html");
    if (!fs::exists(fs::join(web_dir, "index.html"))) throw UserError("--web " + web_dir + ": no index.html");
    if (three_dir.empty())
      three_dir = first_with({fs::join(web_dir, "vendor/three"),
                              std::string(UDE2_SOURCE_DIR) + "/tests/web/node_modules/three"},
                             "build/three.module.js");
    if (!fs::exists(fs::join(three_dir, "build/three.module.js")))
      log::warn("serve",
                "--three {}: no build/three.module.js (scripts/setup.sh installs three.js); the page cannot draw",
                three_dir);
    o.web_dir = web_dir;
    o.three_dir = three_dir;
    const bool own_work_dir = work_dir.empty();
    if (own_work_dir) work_dir = fmt::format("/tmp/ude2-serve-{}", ::getpid());
    runtime::set_threads(threads);
    serve::ModelSet models(checkpoints, o.limits.streams_first);
    int status = 0;
    {
      serve::JobQueue jobs(models, o.limits, work_dir);
      serve::Server server(models, jobs, o);
      std::string names;
      const Json described = models.describe();
      for (const auto& m : described["models"]) names += (names.empty() ? "" : ", ") + m["name"].get<std::string>();
      std::cout << fmt::format("ude2-serve: listening on http://{}:{}/ (models: {}; {} worker(s), queue {}, {} "
                               "stream(s){})",
                               listen.substr(0, colon), server.port(), names, o.limits.workers, o.limits.queue,
                               o.limits.max_streams, token.empty() ? "" : "; bearer token required")
                << std::endl;
      server.run();
      const auto c = jobs.counts();
      std::cout << fmt::format("ude2-serve: stopped ({} jobs done, {} failed, {} cancelled, {} refused)", c.done,
                               c.failed, c.cancelled, c.refused)
                << std::endl;
    }
    if (own_work_dir) std::filesystem::remove_all(work_dir);
    return status;
  });
}
