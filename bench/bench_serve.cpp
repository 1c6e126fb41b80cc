// ude2-serve on loopback: the live stream's latency over WebSocket against the same stream without a network, and a
// bounded load of jobs and streams.
//
// Live: the WAV is sent as a microphone would send it, in chunks of `chunk_ms` at real-time pace. Three paths, each
// `repetitions` times, medians of the per-run figures:
//   - direct: generator::StreamingSynthesis fed in this process, the path of `ude2-data pcm F --realtime |
//     ude2-generate --stream` (latency: a frame's audio arrival to the frame's emission);
//   - ws, server: the same over WebSocket, as the server measures it (arrival at the server to the frame's send);
//   - ws, client: as the client sees it (the chunk's send to the frame's arrival); client - server is the network's
//     share (framing, loopback, the client's read).
// Load: `requests` POST /v1/generate at once (text, 4 s each) against a queue of `queue` jobs and one worker, while
// `streams` streams ask for max_streams 2 slots at real-time pace; then: accepted, refused (503, by limit), done,
// the streams served and refused, the wall time and the process's peak memory.
// The jobs are text (4 s, BVH + GLB) or, with jobs=speech, 4 samples of the WAV (BVH): a speech job's windows let a job
// yield to the streams (limits.streams_first, 0 or 1: the default 1) where a text job is one pass per sample.
// Usage: ude2-bench-serve CHECKPOINT WAV [repetitions=3] [stream_tokens=2] [chunk_ms=100] [requests=24] [streams=3]
//                         [queue=8] [threads=2] [jobs=text|speech] [streams_first=1]
#include <fmt/format.h>
#include <torch/torch.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <mutex>
#include <string>
#include <thread>
#include <unistd.h>
#include <vector>

#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "generator/synthesis.h"
#include "io/audio.h"
#include "serve/client.h"
#include "serve/jobs.h"
#include "serve/server.h"

namespace {

using namespace ude2;
using Clock = std::chrono::steady_clock;

double median(std::vector<double> v) { return generator::nearest_rank(std::move(v), 0.5); }

int64_t status_kb(const char* key) {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind(key, 0) == 0) return std::stoll(line.substr(std::strlen(key)));
  return 0;
}

struct LiveRun {
  double median_ms = 0, p95_ms = 0, max_ms = 0, rtf = 0;
  double server_median_ms = 0, server_p95_ms = 0;
  int64_t frames = 0, windows = 0, expected_frames = 0;
};

// The direct path: StreamingSynthesis at real-time pace, as ude2-generate --stream from a real-time pipe.
LiveRun direct(serve::ServedModel& m, const std::vector<int16_t>& pcm, int64_t stream_tokens, int64_t chunk) {
  auto o = serve::request_options(m, Json::object(), 1, 1, 0);
  const int64_t per_window = o.window_frames / m.model.frames_per_token;
  o.step_tokens = stream_tokens;
  o.context_tokens = per_window - stream_tokens;
  Condition base;
  base.domain = Domain::speech;
  base.speaker = m.speaker("speech", -1);
  torch::NoGradGuard no_grad;
  generator::StreamingSynthesis s(m.model, base, "speech", o);
  generator::ArrivalLog arrivals;
  std::vector<double> latency;
  double compute = 0;
  int64_t windows = 0;
  const auto t0 = Clock::now();
  std::vector<float> f(static_cast<size_t>(chunk));
  for (size_t at = 0; at < pcm.size(); at += static_cast<size_t>(chunk)) {
    std::this_thread::sleep_until(t0 + std::chrono::microseconds(static_cast<int64_t>(at * 1e6 / io::kAudioRate)));
    const size_t n = std::min<size_t>(static_cast<size_t>(chunk), pcm.size() - at);
    for (size_t i = 0; i < n; ++i) f[i] = pcm[at + i] / 32768.0f;
    arrivals.arrived(s.samples() + static_cast<int64_t>(n), Clock::now());
    const auto c0 = Clock::now();
    const auto chunks = s.push(f.data(), static_cast<int64_t>(n));
    compute += std::chrono::duration<double>(Clock::now() - c0).count();
    windows += static_cast<int64_t>(chunks.size());
    for (int64_t k = static_cast<int64_t>(latency.size()); k < s.frames(); ++k)
      latency.push_back(arrivals.latency_ms(std::min(s.sample_of_frame(k), s.samples() - 1), Clock::now()));
  }
  const auto c0 = Clock::now();
  windows += static_cast<int64_t>(s.finish().size());
  compute += std::chrono::duration<double>(Clock::now() - c0).count();
  for (int64_t k = static_cast<int64_t>(latency.size()); k < s.frames(); ++k)
    latency.push_back(arrivals.latency_ms(std::min(s.sample_of_frame(k), s.samples() - 1), Clock::now()));
  LiveRun r;
  r.median_ms = generator::nearest_rank(latency, 0.5);
  r.p95_ms = generator::nearest_rank(latency, 0.95);
  r.rtf = compute > 0 ? pcm.size() / double(io::kAudioRate) / compute : 0;
  r.frames = s.frames();
  r.windows = windows;
  return r;
}

// The same audio over WebSocket at real-time pace; the client's latency from each chunk's send.
LiveRun over_ws(int port, const std::vector<int16_t>& pcm, int64_t stream_tokens, int64_t chunk,
                const std::string& checkpoint) {
  serve::StreamClient c("127.0.0.1", port);
  c.send_text(Json{
      {"type", "start"}, {"checkpoint", checkpoint}, {"modality", "speech"}, {"stream_tokens", stream_tokens}}
                  .dump());
  const auto sk = c.read();
  if (!sk || sk->json.value("type", "") != "skeleton") throw std::runtime_error("stream refused: " + sk->json.dump());
  const double fps = sk->json["fps"];
  generator::ArrivalLog sent;  // when each chunk left the client
  std::mutex mutex;
  std::vector<double> latency;
  Json end;
  int64_t windows = 0;
  std::thread reader([&] {
    while (auto m = c.read()) {
      if (m->binary) {
        const auto s = static_cast<int64_t>(std::llround(m->frame.index / fps * io::kAudioRate));
        std::lock_guard<std::mutex> lock(mutex);
        latency.push_back(sent.latency_ms(s, m->frame.received));
      } else if (m->json["type"] == "window") {
        ++windows;
      } else if (m->json["type"] == "end") {
        end = m->json;
      }
    }
  });
  const auto t0 = Clock::now();
  for (size_t at = 0; at < pcm.size(); at += static_cast<size_t>(chunk)) {
    std::this_thread::sleep_until(t0 + std::chrono::microseconds(static_cast<int64_t>(at * 1e6 / io::kAudioRate)));
    const size_t n = std::min<size_t>(static_cast<size_t>(chunk), pcm.size() - at);
    {
      std::lock_guard<std::mutex> lock(mutex);
      sent.arrived(static_cast<int64_t>(at + n), Clock::now());
    }
    c.send_pcm(pcm.data() + at, n);
  }
  c.send_text(R"({"type": "end"})");
  reader.join();
  LiveRun r;
  r.median_ms = generator::nearest_rank(latency, 0.5);
  r.p95_ms = generator::nearest_rank(latency, 0.95);
  r.max_ms = generator::nearest_rank(latency, 1.0);
  r.frames = static_cast<int64_t>(latency.size());
  r.windows = windows;
  if (end.is_object()) {
    r.server_median_ms = end["latency_ms"]["median"];
    r.server_p95_ms = end["latency_ms"]["p95"];
    r.rtf = end["rtf"];
    r.expected_frames = end["frames"];
  }
  return r;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: ude2-bench-serve CHECKPOINT WAV [repetitions=3] [stream_tokens=2] [chunk_ms=100] "
                         "[requests=24] [streams=3] [queue=8] [threads=2]\n");
    return 2;
  }
  auto arg = [&](int i, int64_t fallback) { return argc > i ? std::atoll(argv[i]) : fallback; };
  const std::string checkpoint = argv[1], wav = argv[2];
  const int64_t reps = arg(3, 3), stream_tokens = arg(4, 2), chunk_ms = arg(5, 100), requests = arg(6, 24),
                streams = arg(7, 3), queue = arg(8, 8), threads = arg(9, 2);
  const std::string job_kind = argc > 10 ? argv[10] : "text";
  const bool streams_first = arg(11, 1) != 0;
  log::init("warn");
  runtime::set_threads(threads);
  const auto w = io::decode_audio(wav, io::kAudioRate).samples.contiguous();
  std::vector<int16_t> pcm(static_cast<size_t>(w.numel()));
  for (size_t i = 0; i < pcm.size(); ++i)
    pcm[i] = static_cast<int16_t>(std::clamp<long>(std::lround(w.data_ptr<float>()[i] * 32768.0f), -32768, 32767));
  const int64_t chunk = chunk_ms * io::kAudioRate / 1000;

  serve::ModelSet models({"bench=" + checkpoint}, streams_first);
  serve::ServeLimits limits;
  limits.streams_first = streams_first;
  limits.queue = queue;
  limits.max_streams = 2;
  const std::string work = fmt::format("/tmp/ude2-bench-serve-{}", ::getpid());
  serve::JobQueue jobs(models, limits, work);
  serve::ServerOptions so;
  so.port = 0;
  so.limits = limits;
  so.web_dir = work;
  serve::Server server(models, jobs, so);
  std::thread running([&] { server.run(); });
  const int port = server.port();

  std::printf("# ude2-serve on loopback: %s, %.1f s of %s, %lld new tokens per window, %lld ms chunks at real-time "
              "pace, %lld intra-op threads\n\n",
              checkpoint.c_str(), pcm.size() / double(io::kAudioRate), wav.c_str(), (long long)stream_tokens,
              (long long)chunk_ms, (long long)threads);
  std::vector<LiveRun> d, n;
  for (int64_t i = 0; i < reps; ++i) {
    d.push_back(direct(models.find("bench"), pcm, stream_tokens, chunk));
    n.push_back(over_ws(port, pcm, stream_tokens, chunk, "bench"));
  }
  auto med = [](const std::vector<LiveRun>& v, double LiveRun::*f) {
    std::vector<double> x;
    for (const auto& r : v) x.push_back(r.*f);
    return median(x);
  };
  std::printf("| path (median of %lld runs) | latency median (ms) | p95 (ms) | real-time factor | frames | windows | "
              "dropped windows |\n|---|---|---|---|---|---|---|\n",
              (long long)reps);
  std::printf("| direct (ude2-generate --stream) | %.0f | %.0f | %.2f | %lld | %lld | - |\n",
              med(d, &LiveRun::median_ms), med(d, &LiveRun::p95_ms), med(d, &LiveRun::rtf), (long long)d[0].frames,
              (long long)d[0].windows);
  const int64_t dropped = d[0].windows - n[0].windows;
  std::printf("| WebSocket, at the server | %.0f | %.0f | %.2f | %lld | %lld | %lld |\n",
              med(n, &LiveRun::server_median_ms), med(n, &LiveRun::server_p95_ms), med(n, &LiveRun::rtf),
              (long long)n[0].expected_frames, (long long)n[0].windows, (long long)dropped);
  std::printf("| WebSocket, at the client | %.0f | %.0f | - | %lld | %lld | %lld |\n", med(n, &LiveRun::median_ms),
              med(n, &LiveRun::p95_ms), (long long)n[0].frames, (long long)n[0].windows, (long long)dropped);
  std::printf("\nthe network's share (client - server): median %.1f ms, p95 %.1f ms; over the direct path: median "
              "%.1f ms\n\n",
              med(n, &LiveRun::median_ms) - med(n, &LiveRun::server_median_ms),
              med(n, &LiveRun::p95_ms) - med(n, &LiveRun::server_p95_ms),
              med(n, &LiveRun::median_ms) - med(d, &LiveRun::median_ms));

  // ---- load
  const std::string wav_base64 = runtime::base64_encode(fs::read_file(wav));
  const int64_t rss0 = status_kb("VmRSS:");
  std::atomic<int> accepted{0}, refused{0}, other{0}, served{0}, stream_refused{0};
  std::vector<std::string> ids(static_cast<size_t>(requests));
  std::vector<std::thread> threads_;
  std::vector<double> stream_p95(static_cast<size_t>(streams), -1), stream_max(static_cast<size_t>(streams), -1);
  const auto t0 = Clock::now();
  for (int64_t i = 0; i < requests; ++i)
    threads_.emplace_back([&, i] {
      const Json request =
          job_kind == "speech"
              ? Json{{"modality", "speech"},
                     {"audio_base64", wav_base64},
                     {"seed", i},
                     {"num", 4},
                     {"formats", {"bvh"}}}
              : Json{{"text", "a person walks and waves"}, {"seconds", 4}, {"seed", i}, {"formats", {"bvh", "glb"}}};
      const auto a = serve::http_request("127.0.0.1", port, "POST", "/v1/generate", request.dump());
      if (a.status == 202) ++accepted, ids[static_cast<size_t>(i)] = a.json()["id"];
      else if (a.status == 503) ++refused;
      else ++other;
    });
  for (int64_t k = 0; k < streams; ++k)
    threads_.emplace_back([&, k] {
      try {
        const auto r = over_ws(port, pcm, stream_tokens, chunk, "bench");
        ++served;
        stream_p95[static_cast<size_t>(k)] = r.p95_ms;
        stream_max[static_cast<size_t>(k)] = r.max_ms;
      } catch (const std::exception&) {
        ++stream_refused;
      }
    });
  for (auto& t : threads_) t.join();
  int done = 0, lost = 0;
  for (const auto& id : ids) {
    if (id.empty()) continue;
    for (;;) {
      const Json s = serve::http_request("127.0.0.1", port, "GET", "/v1/jobs/" + id).json();
      const std::string st = s.value("status", "");
      if (st == "done") {
        ++done;
        break;
      }
      if (st == "failed" || st == "cancelled" || st.empty()) {
        ++lost;
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  }
  const double wall = std::chrono::duration<double>(Clock::now() - t0).count();
  std::string p95s;
  for (size_t k = 0; k < stream_p95.size(); ++k)
    if (stream_p95[k] >= 0)
      p95s += (p95s.empty() ? "" : ", ") + fmt::format("{:.0f} / {:.0f}", stream_p95[k], stream_max[k]);
  std::printf("| load | figure |\n|---|---|\n");
  std::printf("| generate requests at once | %lld %s jobs (queue %lld, 1 worker; streams_first %d) |\n",
              (long long)requests, job_kind.c_str(), (long long)queue, streams_first ? 1 : 0);
  std::printf("| accepted (202) / refused (503, limit queue) / other | %d / %d / %d |\n", accepted.load(),
              refused.load(), other.load());
  std::printf("| accepted jobs done / lost | %d / %d |\n", done, lost);
  std::printf("| streams at once (max_streams 2): served / refused | %d / %d |\n", served.load(),
              stream_refused.load());
  std::printf("| served streams' client latency p95 / max under the load (ms) | %s |\n", p95s.c_str());
  std::printf("| wall time (s) | %.1f |\n", wall);
  std::printf("| resident memory before / after / peak (MB) | %lld / %lld / %lld |\n", (long long)rss0 / 1024,
              (long long)status_kb("VmRSS:") / 1024, (long long)status_kb("VmHWM:") / 1024);
  server.stop();
  running.join();
  return lost == 0 && other == 0 ? 0 : 1;
}
