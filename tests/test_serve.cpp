// ude2-serve as its users meet it, on loopback: every endpoint through the C++ client (serve/client.h), a job from
// text and one from an uploaded WAV to their files, cancelling a queued and a running job, bad requests of every
// kind (each a 4xx with one JSON error, the server up after them), the token, the WebSocket stream against
// `ude2-generate --stream` on the same audio frame for frame, a client that vanishes, SIGTERM draining a running
// job, a bounded load, and the page in Debian's headless Chromium (tests/web/serve_page.mjs).
#include <catch2/catch.hpp>

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>
#include <thread>

#include <fmt/format.h>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "core/runtime.h"
#include "helpers.h"
#include "io/audio.h"
#include "io/bvh.h"
#include "io/motion_file.h"
#include "motion/rotations.h"
#include "serve/client.h"
#include "serve/jobs.h"
#include "serve/request.h"
#include "serve/server.h"

using namespace ude2;
using Catch::Matchers::Contains;

namespace {

const char* kCheckpoint = "tests/data/golden/generate/checkpoint";  // tiny, untrained: text and speech
const char* kSpeech = "tests/data/golden/generate/speech.wav";      // 2 s, 16 kHz mono PCM16

// A server on a free loopback port, serving the golden checkpoint as "golden", in this process.
struct Running {
  serve::ModelSet models;
  test::TempDir dir{"serve"};
  serve::JobQueue jobs;
  serve::Server server;
  std::thread thread;
  explicit Running(const serve::ServeLimits& limits = {}, const std::string& token = "")
      : models({std::string("golden=") + kCheckpoint}), jobs(models, limits, dir.file("jobs")),
        server(models, jobs, options(limits, token)) {
    thread = std::thread([this] { server.run(); });
  }
  ~Running() {
    server.stop();
    thread.join();
  }
  static serve::ServerOptions options(const serve::ServeLimits& limits, const std::string& token) {
    serve::ServerOptions o;
    o.port = 0;
    o.token = token;
    o.limits = limits;
    o.web_dir = std::string(UDE2_SOURCE_DIR) + "/web";
    o.three_dir = std::string(UDE2_SOURCE_DIR) + "/tests/web/node_modules/three";
    return o;
  }
  int port() const { return server.port(); }
  serve::HttpAnswer get(const std::string& target, const serve::Headers& h = {}) const {
    return serve::http_request("127.0.0.1", port(), "GET", target, "", h);
  }
  serve::HttpAnswer post(const std::string& body, const serve::Headers& h = {}) const {
    return serve::http_request("127.0.0.1", port(), "POST", "/v1/generate", body, h);
  }
  // The job's status once it has ended (done, failed, cancelled), polled.
  Json wait(const std::string& id, double timeout_s = 120) const {
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(static_cast<int>(timeout_s));
    for (;;) {
      const Json s = get("/v1/jobs/" + id).json();
      const std::string st = s.value("status", "");
      if (st == "done" || st == "failed" || st == "cancelled" || std::chrono::steady_clock::now() > until) return s;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  }
};

std::string multipart(const std::string& request, const std::string& audio, const std::string& boundary = "b0undary") {
  return "--" + boundary + "\r\nContent-Disposition: form-data; name=\"request\"\r\n\r\n" + request + "\r\n--" +
         boundary + "\r\nContent-Disposition: form-data; name=\"audio\"; filename=\"a.wav\"\r\nContent-Type: " +
         "audio/wav\r\n\r\n" + audio + "\r\n--" + boundary + "--\r\n";
}
const serve::Headers kMultipart = {{"Content-Type", "multipart/form-data; boundary=b0undary"}};

// The golden speech as PCM16 samples (the file is PCM16, so decode * 32768 gives them back exactly).
std::vector<int16_t> speech_pcm() {
  const auto w = io::decode_audio(kSpeech, io::kAudioRate).samples.contiguous();
  std::vector<int16_t> out(static_cast<size_t>(w.numel()));
  for (size_t i = 0; i < out.size(); ++i) out[i] = static_cast<int16_t>(std::lround(w.data_ptr<float>()[i] * 32768.0f));
  return out;
}

int64_t rss_mb() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::stoll(line.substr(6)) / 1024;
  return 0;
}

}  // namespace

TEST_CASE("requests: JSON and multipart parsed and checked against the limits", "[serve]") {
  serve::ServeLimits limits;
  limits.max_samples = 4;
  const auto r = serve::parse_generate_request(
      "application/json",
      R"({"text": "a person waves", "seconds": 3, "seed": 7, "num": 2, "sampling": {"kind": "topp"},
          "formats": ["bvh", "glb", "bvh"]})",
      limits);
  CHECK(r.modality == "text");
  CHECK(r.seed == 7);
  CHECK(r.num == 2);
  CHECK(r.formats == std::vector<std::string>{"bvh", "glb"});
  CHECK(r.sampling == Json{{"kind", "sample"}, {"top_k", 0}, {"top_p", 0.9}});
  const std::string wav = fs::read_file(kSpeech);
  const auto m = serve::parse_generate_request("multipart/form-data; boundary=\"b0undary\"",
                                               multipart(R"({"seed": 3})", wav), limits);
  CHECK(m.modality == "speech");
  CHECK(m.audio == wav);
  CHECK(m.audio_ext == ".wav");
  const auto b64 = serve::parse_generate_request(
      "application/json", R"({"modality": "music", "audio_base64": ")" + runtime::base64_encode(wav) + "\"}", limits);
  CHECK(b64.audio == wav);
  auto refusal = [&](const std::string& type, const std::string& body) {
    try {
      serve::parse_generate_request(type, body, limits);
    } catch (const serve::HttpError& e) {
      return std::to_string(e.status) + " " + e.what() + (e.limit.empty() ? "" : " [" + e.limit + "]");
    }
    return std::string("(accepted)");
  };
  CHECK(refusal("application/json", R"({"num": 5, "text": "x"})") ==
        "413 num: 5 samples, over the limit of 4 (limits.max_samples) [max_samples]");
  CHECK(refusal("application/json", R"({"txt": "x"})") == "400 txt: unknown key (did you mean 'text'?)");
  CHECK(refusal("application/json", R"({"text": "x", "seed": 1.5})") ==
        "400 seed: expected an integer in [0, 2147483647], got 1.5");
  CHECK(refusal("multipart/form-data", "x") == "400 multipart/form-data: the Content-Type has no boundary");
  CHECK(refusal("multipart/form-data; boundary=zz",
                "--zz\r\nContent-Disposition: form-data; name=\"audio\"\r\n\r\nab") ==
        "400 multipart/form-data: part 'audio' does not end with the boundary");
  CHECK(serve::error_json(serve::HttpError(413, "too big", "max_body_bytes")) ==
        R"({"error":"too big","limit":"max_body_bytes","status":413})");
  CHECK(serve::safe_name("stage3_speech"));
  CHECK_FALSE(serve::safe_name("../runs"));
  CHECK_FALSE(serve::safe_name(".hidden"));
}

TEST_CASE("ModelLock: a job yields to a waiting stream at its next window, unless streams_first is off", "[serve]") {
  for (const bool first : {true, false}) {
    INFO("streams_first " << first);
    serve::ModelLock lock;
    lock.streams_first = first;
    std::mutex m;
    std::vector<std::string> events;
    auto note = [&](const char* e) {
      std::lock_guard<std::mutex> g(m);
      events.push_back(e);
    };
    auto job = lock.job();
    std::thread stream([&] {
      auto held = lock.stream();
      note("stream window");
    });
    std::this_thread::sleep_for(std::chrono::milliseconds(100));  // the stream is waiting
    lock.yield(job);
    note("job's next window");
    job.unlock();
    stream.join();
    CHECK(events == (first ? std::vector<std::string>{"stream window", "job's next window"}
                           : std::vector<std::string>{"job's next window", "stream window"}));
  }
}

TEST_CASE("ude2-serve: the models, a text job and an uploaded WAV's job to their files, the page's files", "[serve]") {
  Running s;
  const auto models = s.get("/v1/models");
  REQUIRE(models.status == 200);
  const Json m = models.json()["models"][0];
  CHECK(m["name"] == "golden");
  CHECK(m["domains"] == Json{"text", "speech"});
  CHECK(m["skeleton"]["fps"] == 30.0);

  const auto submitted =
      s.post(R"({"text": "a person walks forward", "seconds": 2, "formats": ["bvh", "npz", "glb"]})");
  REQUIRE(submitted.status == 202);
  const std::string id = submitted.json()["id"];
  const Json done = s.wait(id);
  REQUIRE(done["status"] == "done");
  CHECK(done["progress"] == 1.0);
  REQUIRE(done["files"].size() == 3);
  const Json bvh = done["files"][0];
  CHECK(bvh["name"] == "sample_000.bvh");
  CHECK(bvh["frames"] == 60);
  const auto file = s.get(bvh["url"]);
  CHECK(file.status == 200);
  CHECK(file.body.size() == bvh["bytes"].get<size_t>());
  test::TempDir dir("serve-files");
  fs::write_file_atomic(dir.file("a.bvh"), file.body);
  CHECK(io::read_bvh(dir.file("a.bvh")).num_frames() == 60);
  fs::write_file_atomic(dir.file("a.npz"), s.get(done["files"][1]["url"]).body);
  CHECK(io::read_motion(dir.file("a.npz")).num_frames() == 60);
  CHECK(s.get(done["files"][2]["url"]).content_type == "model/gltf-binary");

  const auto audio = s.post(
      multipart(R"({"checkpoint": "golden", "formats": ["bvh"], "seed": 2})", fs::read_file(kSpeech)), kMultipart);
  REQUIRE(audio.status == 202);
  const Json a = s.wait(audio.json()["id"]);
  REQUIRE(a["status"] == "done");
  CHECK(a["modality"] == "speech");
  CHECK(a["files"][0]["frames"] == 60);  // 2 s at 30 fps
  CHECK(s.get(a["audio"]).body == fs::read_file(kSpeech));
  // One byte range, as <audio> asks when it seeks.
  const auto part = s.get(a["audio"], {{"Range", "bytes=4-11"}});
  CHECK(part.status == 206);
  CHECK(part.body == fs::read_file(kSpeech).substr(4, 8));
  CHECK(s.get(a["audio"], {{"Range", "bytes=-4"}}).body == fs::read_file(kSpeech).substr(64040));
  CHECK(s.get(a["audio"], {{"Range", "bytes=99999999-"}}).status == 416);

  // The page and its modules, served by the binary.
  const auto page = s.get("/");
  CHECK(page.status == 200);
  CHECK_THAT(page.body, Contains("importmap"));
  CHECK(s.get("/static/app.js").content_type == "text/javascript; charset=utf-8");
  if (test::have_input(fs::exists("tests/web/node_modules/three"), "tests/web/node_modules/three (scripts/setup.sh)")) {
    CHECK(s.get("/vendor/three/build/three.module.js").status == 200);
    CHECK(s.get("/vendor/three/examples/jsm/controls/OrbitControls.js").status == 200);
    CHECK(s.get("/vendor/three/package.json").status == 404);  // only the ES modules
  }
  const Json health = s.get("/v1/health").json();
  CHECK(health["jobs"]["done"] == 2);
  CHECK(health["status"] == "ok");
}

TEST_CASE("ude2-serve: a queued job cancelled at once, a running one at its next window, a finished one deleted or "
          "expired",
          "[serve]") {
  serve::ServeLimits limits;
  limits.job_ttl_s = 1.0;
  Running s(limits);
  // 8 samples of 60 s of speech (400 windows) keep the one worker busy well past the cancel.
  test::TempDir audio("serve-cancel");
  io::write_wav(audio.file("long.wav"), 0.1f * torch::sin(torch::arange(60 * io::kAudioRate) * 0.05), io::kAudioRate);
  const auto long_job = s.post(multipart(R"({"num": 8})", fs::read_file(audio.file("long.wav"))), kMultipart);
  const auto queued = s.post(R"({"text": "a person waves"})");
  REQUIRE(long_job.status == 202);
  REQUIRE(queued.status == 202);
  const std::string a = long_job.json()["id"], b = queued.json()["id"];
  CHECK(queued.json()["position"] == 1);
  const auto cancelled = serve::http_request("127.0.0.1", s.port(), "DELETE", "/v1/jobs/" + b);
  CHECK(cancelled.status == 200);
  CHECK(cancelled.json()["status"] == "cancelled");
  while (s.get("/v1/jobs/" + a).json()["status"] == "queued") std::this_thread::sleep_for(std::chrono::milliseconds(5));
  CHECK(serve::http_request("127.0.0.1", s.port(), "DELETE", "/v1/jobs/" + a).status == 200);
  const Json ended = s.wait(a);
  CHECK(ended["status"] == "cancelled");
  CHECK(ended["files"].empty());
  CHECK_FALSE(fs::exists(s.dir.file("jobs/" + a)));

  const auto quick = s.post(R"({"text": "a person waves", "seconds": 1})");
  const std::string c = quick.json()["id"];
  REQUIRE(s.wait(c)["status"] == "done");
  // A finished job expires limits.job_ttl_s after it ended, files and all.
  const auto expiring = s.post(R"({"text": "a person waves", "seconds": 1})");
  const std::string e = expiring.json()["id"];
  REQUIRE(s.wait(e)["status"] == "done");
  CHECK(s.get("/v1/jobs/" + e).json()["expires_in_s"].get<double>() <= 1.0);
  std::this_thread::sleep_for(std::chrono::milliseconds(1800));
  CHECK(s.get("/v1/jobs/" + e).status == 404);
  CHECK_FALSE(fs::exists(s.dir.file("jobs/" + e)));
  CHECK_FALSE(fs::exists(s.dir.file("jobs/" + c)));  // c expired too: deleting it below is a 404
  const auto again = s.post(R"({"text": "a person waves", "seconds": 1})");
  const std::string c2 = again.json()["id"];
  REQUIRE(s.wait(c2)["status"] == "done");
  REQUIRE(fs::exists(s.dir.file("jobs/" + c2)));
  CHECK(serve::http_request("127.0.0.1", s.port(), "DELETE", "/v1/jobs/" + c2).json()["status"] == "deleted");
  CHECK_FALSE(fs::exists(s.dir.file("jobs/" + c2)));
  CHECK(s.get("/v1/jobs/" + c2).status == 404);
  const Json counts = s.get("/v1/health").json()["jobs"];
  CHECK(counts["cancelled"] == 2);
  CHECK(counts["done"] == 3);
}

TEST_CASE("ude2-serve: 25 kinds of bad request, each a 4xx with one JSON error naming the limit; the server up",
          "[serve]") {
  serve::ServeLimits limits;
  limits.max_body_bytes = 1 << 20;
  limits.max_audio_seconds = 1.5;
  limits.max_samples = 4;
  limits.max_text_bytes = 100;
  limits.max_seconds = 30;
  Running s(limits);
  const std::string wav = fs::read_file(kSpeech);
  struct Bad {
    std::string what, method, target, body;
    serve::Headers headers;
    int status;
    std::string message, limit;
  };
  const std::vector<Bad> cases = {
      {"oversize body",
       "POST",
       "/v1/generate",
       std::string(1 << 21, ' '),
       {},
       413,
       "over 1048576 bytes",
       "max_body_bytes"},
      {"bad JSON", "POST", "/v1/generate", "{\"text\": ", {}, 400, "invalid JSON", ""},
      {"not an object", "POST", "/v1/generate", "[1, 2]", {}, 400, "expected a JSON object", ""},
      {"unknown key", "POST", "/v1/generate", R"({"text": "x", "sede": 1})", {}, 400, "did you mean 'seed'", ""},
      {"wrong type", "POST", "/v1/generate", R"({"text": 5})", {}, 400, "text: expected a string, got number", ""},
      {"unknown checkpoint",
       "POST",
       "/v1/generate",
       R"({"checkpoint": "nope", "text": "x"})",
       {},
       404,
       "not loaded (loaded: golden)",
       ""},
      {"a path for a checkpoint",
       "POST",
       "/v1/generate",
       R"({"checkpoint": "../../runs/x", "text": "x"})",
       {},
       400,
       "not a path",
       ""},
      {"a modality the model lacks",
       "POST",
       "/v1/generate",
       R"({"modality": "music", "audio_base64": "UklGRg=="})",
       {},
       415,
       "not a wav",
       ""},
      {"no caption", "POST", "/v1/generate", R"({"modality": "text"})", {}, 400, "text: required", ""},
      {"too many samples",
       "POST",
       "/v1/generate",
       R"({"text": "x", "num": 5})",
       {},
       413,
       "limits.max_samples",
       "max_samples"},
      {"too many seconds",
       "POST",
       "/v1/generate",
       R"({"text": "x", "seconds": 31})",
       {},
       413,
       "limits.max_seconds",
       "max_seconds"},
      {"a long caption",
       "POST",
       "/v1/generate",
       R"({"text": ")" + std::string(101, 'a') + "\"}",
       {},
       413,
       "limits.max_text_bytes",
       "max_text_bytes"},
      {"another content type",
       "POST",
       "/v1/generate",
       "text=x",
       {{"Content-Type", "text/plain"}},
       415,
       "expected application/json or multipart/form-data",
       ""},
      {"audio that is not audio", "POST", "/v1/generate", multipart("{}", "hello"), kMultipart, 415,
       "not a wav, flac, ogg or mp3", ""},
      {"a corrupt WAV", "POST", "/v1/generate", multipart("{}", wav.substr(0, 30)), kMultipart, 400, "audio", ""},
      {"audio over the limit", "POST", "/v1/generate", multipart("{}", wav), kMultipart, 413,
       "limits.max_audio_seconds", "max_audio_seconds"},
      {"a speaker the model lacks", "POST", "/v1/generate", multipart(R"({"speaker": 3})", wav), kMultipart, 400,
       "has speakers 0..2", ""},
      {"text longer than the decoder",
       "POST",
       "/v1/generate",
       R"({"text": "x", "seconds": 13})",
       {},
       400,
       "more than model 'golden''s 96 tokens (12.8 s)",
       ""},
      {"a bad sampling value",
       "POST",
       "/v1/generate",
       R"({"text": "x", "sampling": {"temperature": -1}})",
       {},
       400,
       "sampling.temperature: expected a number > 0",
       ""},
      {"an unknown format",
       "POST",
       "/v1/generate",
       R"({"text": "x", "formats": ["fbx"]})",
       {},
       400,
       "unknown format 'fbx'",
       ""},
      {"an unknown job", "GET", "/v1/jobs/0123456789abcdef", "", {}, 404, "unknown or expired", ""},
      {"a path for a file", "GET", "/v1/jobs/0123456789abcdef/files/..%2f..%2fetc%2fpasswd", "", {}, 404, "", ""},
      {"a climbing three.js path",
       "GET",
       "/vendor/three/build/../../../../etc/passwd.js",
       "",
       {},
       404,
       "not found",
       ""},
      {"a wrong method", "DELETE", "/v1/models", "", {}, 405, "method not allowed", ""},
      {"an unknown route", "GET", "/v2/anything", "", {}, 404, "no such route", ""},
      {"the stream without an upgrade", "GET", "/v1/stream", "", {}, 426, "a WebSocket", ""},
  };
  for (const auto& c : cases) {
    INFO(c.what);
    const auto a = serve::http_request("127.0.0.1", s.port(), c.method, c.target, c.body, c.headers);
    CHECK(a.status == c.status);
    CHECK(a.content_type == "application/json");
    const Json j = a.json();
    REQUIRE(j.is_object());
    CHECK(j["status"] == c.status);
    CHECK_THAT(j.value("error", ""), Contains(c.message));
    CHECK(j.value("limit", "") == c.limit);
    CHECK(j.value("error", "").find('\n') == std::string::npos);
  }
  // Not HTTP at all, and headers beyond 16 KiB.
  CHECK_THAT(serve::raw_exchange("127.0.0.1", s.port(), "\x16\x03\x01 hello\r\n\r\n"),
             Contains("400 Bad Request") && Contains("not an HTTP/1.1 request"));
  CHECK_THAT(serve::raw_exchange("127.0.0.1", s.port(),
                                 "GET / HTTP/1.1\r\nX-Big: " + std::string(20000, 'a') + "\r\n\r\n"),
             Contains("431") && Contains("\"limit\":\"header_bytes\""));
  CHECK(s.get("/v1/health").json()["status"] == "ok");
  CHECK(std::filesystem::is_empty(s.dir.file("jobs")));  // nothing left of a refused job
}

TEST_CASE("ude2-serve: the token on every request and the upgrade; another address needs one", "[serve]") {
  Running s({}, "s3cret");
  const auto none = s.get("/v1/models");
  CHECK(none.status == 401);
  CHECK(none.json()["limit"] == "token");
  CHECK(s.get("/v1/models", {{"Authorization", "Bearer wrong"}}).status == 401);
  CHECK(s.get("/v1/models", {{"Authorization", "Bearer s3cret"}}).status == 200);
  CHECK(s.get("/static/app.js").status == 401);
  CHECK(s.get("/?token=s3cret").status == 200);
  CHECK_THAT(serve::raw_exchange("127.0.0.1", s.port(), "GET /?token=s3cret HTTP/1.1\r\nConnection: close\r\n\r\n", 2),
             Contains("Set-Cookie: ude2_token=s3cret; Path=/; HttpOnly; SameSite=Strict"));
  CHECK(s.get("/static/app.js", {{"Cookie", "a=1; ude2_token=s3cret"}}).status == 200);
  CHECK_THAT(test::error_of([&] { serve::StreamClient c("127.0.0.1", s.port()); }), Contains("upgrade refused"));
  CHECK_THAT(serve::raw_exchange("127.0.0.1", s.port(),
                                 "GET /v1/stream HTTP/1.1\r\nHost: x\r\nConnection: Upgrade\r\nUpgrade: websocket\r\n"
                                 "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
                                 2),
             Contains("401 Unauthorized") && Contains("\"limit\":\"token\""));
  serve::StreamClient ok("127.0.0.1", s.port(), "s3cret");
  ok.send_text(R"({"type": "start", "modality": "speech"})");
  CHECK(ok.read()->json["type"] == "skeleton");
  ok.close();

  const std::string serve = test::program("ude2-serve") + " --checkpoint " + kCheckpoint;
  auto r = test::run_command(serve + " --listen 0.0.0.0:0");
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("error: --listen 0.0.0.0:0: not a loopback address; serving other machines needs "
                                "--token"));
  r = test::run_command(serve + " --set limits.queu=3");
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("limits.queu") && Contains("queue"));
  r = test::run_command(test::program("ude2-serve") + " --checkpoint tests/data/nope");
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("tests/data/nope"));
}

TEST_CASE("ude2-serve's stream: the frames of ude2-generate --stream on the same WAV; refusals; a vanished client",
          "[serve]") {
  serve::ServeLimits limits;
  limits.max_streams = 1;
  Running s(limits);
  test::TempDir dir("serve-stream");
  // The reference: ude2-generate --stream, its frames an npz per window.
  const auto r = test::run_command(test::program("ude2-generate") + " --threads 1 --checkpoint " + kCheckpoint +
                                   " --stream --speech " + kSpeech + " --stream-tokens 2 --out " + dir.file("ref.npz"));
  REQUIRE(r.status == 0);
  std::vector<torch::Tensor> rotations, translations;
  double metres = 1;
  for (int k = 0;; ++k) {
    const std::string f = dir.file(fmt::format("ref_{:05d}.npz", k));
    if (!fs::exists(f)) break;
    const auto clip = io::read_motion(f);
    rotations.push_back(clip.rotations);
    translations.push_back(clip.root_translation);
    metres = clip.skeleton.metres_per_unit;
  }
  REQUIRE(!rotations.empty());
  const auto q_ref = axis_angle_to_quaternion(torch::cat(rotations)).contiguous();  // [T, J, 4] w x y z
  const auto t_ref = (torch::cat(translations) * metres).contiguous();

  serve::StreamClient c("127.0.0.1", s.port());
  c.send_text(R"({"type": "start", "checkpoint": "golden", "modality": "speech", "seed": 1, "stream_tokens": 2})");
  const auto skeleton = c.read();
  REQUIRE(skeleton);
  REQUIRE(skeleton->json["type"] == "skeleton");
  const int64_t joints = static_cast<int64_t>(skeleton->json["joints"].size());
  CHECK(joints == q_ref.size(1));
  CHECK(skeleton->json["frame_bytes"] == 16 + 16 * joints);

  // A second stream while the first holds the one slot: refused.
  {
    serve::StreamClient second("127.0.0.1", s.port());
    second.send_text(R"({"type": "start", "modality": "speech"})");
    const auto m = second.read();
    REQUIRE(m);
    CHECK(m->json["type"] == "error");
    CHECK(m->json["limit"] == "max_streams");
    CHECK_FALSE(second.read());
    CHECK(second.close_code() == 1013);
  }

  const auto pcm = speech_pcm();
  std::vector<serve::StreamFrame> frames;
  Json end;
  int64_t windows = 0;
  std::thread reader([&] {
    while (auto m = c.read()) {
      if (m->binary) frames.push_back(m->frame);
      else if (m->json["type"] == "window") ++windows;
      else if (m->json["type"] == "end") end = m->json;
    }
  });
  for (size_t at = 0; at < pcm.size(); at += 1234) c.send_pcm(pcm.data() + at, std::min<size_t>(1234, pcm.size() - at));
  c.send_text(R"({"type": "end"})");
  reader.join();
  REQUIRE(end.is_object());
  REQUIRE(static_cast<int64_t>(frames.size()) == q_ref.size(0));
  CHECK(end["frames"] == q_ref.size(0));
  CHECK(end["windows"] == windows);
  CHECK(windows > 1);
  double worst = 0, worst_t = 0;
  for (size_t f = 0; f < frames.size(); ++f) {
    CHECK(frames[f].index == f);
    for (int64_t j = 0; j < joints; ++j) {
      const float* q = frames[f].quaternions.data() + 4 * j;  // x y z w
      const auto ref = q_ref[static_cast<int64_t>(f)][j];
      const double dot = q[3] * ref[0].item<float>() + q[0] * ref[1].item<float>() + q[1] * ref[2].item<float>() +
                         q[2] * ref[3].item<float>();
      worst = std::max(worst, 1.0 - std::abs(dot));
    }
    for (int k = 0; k < 3; ++k)
      worst_t = std::max(worst_t, std::abs(double(frames[f].translation[k]) - t_ref[int64_t(f)][k].item<double>()));
  }
  CHECK(worst < 1e-6);
  CHECK(worst_t < 1e-5);

  // The server frees a stream's slot just after its close: wait for that before the next stream.
  auto settle = [&] {
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (s.get("/v1/health").json()["streams"]["open"] != 0 && std::chrono::steady_clock::now() < until)
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    return s.get("/v1/health").json()["streams"]["open"] == 0;
  };
  CHECK(settle());
  // Text where PCM is expected; an odd number of bytes; a first message that is not start.
  auto refused = [&](const std::function<void(serve::StreamClient&)>& act) {
    serve::StreamClient k("127.0.0.1", s.port());
    act(k);
    std::optional<serve::StreamClient::Message> m;
    while ((m = k.read()) && m->json.value("type", "") != "error") {
    }
    const std::string error = m ? m->json.value("error", "") : "(no error message)";
    while (k.read()) {
    }
    settle();
    return error + " [" + std::to_string(k.close_code()) + "]";
  };
  CHECK_THAT(refused([](auto& k) {
               k.send_text(R"({"type": "start", "modality": "speech"})");
               k.send_text("hello");
             }),
             Contains("expected binary PCM16") && Contains("[1003]"));
  CHECK_THAT(refused([](auto& k) {
               k.send_text(R"({"type": "start", "modality": "speech"})");
               k.send_binary("abc");
             }),
             Contains("a binary message of 3 bytes") && Contains("[1003]"));
  CHECK_THAT(refused([](auto& k) { k.send_binary("ab"); }),
             Contains("the first message must be") && Contains("[1008]"));
  CHECK_THAT(refused([](auto& k) { k.send_text(R"({"type": "start", "modality": "text"})"); }),
             Contains("expected music or speech"));
  CHECK_THAT(refused([](auto& k) { k.send_text(R"({"type": "start", "modality": "speech", "checkpoint": "x"})"); }),
             Contains("not loaded"));
  CHECK_THAT(refused([](auto& k) {
               k.send_text(R"({"type": "start", "modality": "speech", "sampling": {"kind": "x"}})");
             }),
             Contains("sampling.kind: expected greedy, sas, topk or topp"));
  CHECK_THAT(refused([](auto& k) {
               k.send_text(R"({"type": "start", "modality": "speech", "sampling": {"schedule": "official"}})");
             }),
             Contains("the official schedule") && Contains("has no stream form"));

  // A client that vanishes mid-stream frees its slot: the next one streams.
  {
    serve::StreamClient gone("127.0.0.1", s.port());
    gone.send_text(R"({"type": "start", "modality": "speech"})");
    REQUIRE(gone.read()->json["type"] == "skeleton");
    gone.send_pcm(pcm.data(), 8000);
    gone.drop();
  }
  CHECK(settle());
  serve::StreamClient next("127.0.0.1", s.port());  // the sampling names of a job's request (sas, ...) here too
  next.send_text(R"({"type": "start", "modality": "speech", "sampling": {"kind": "sas", "top_k": 10}})");
  CHECK(next.read()->json["type"] == "skeleton");
  next.close();
}

TEST_CASE("ude2-serve's stream switches its signal on a control message, on one context; a bad switch is refused",
          "[serve]") {
  Running s(serve::ServeLimits{});
  const auto pcm = speech_pcm();
  const size_t half = pcm.size() / 2;
  serve::StreamClient c("127.0.0.1", s.port());
  c.send_text(R"({"type": "start", "checkpoint": "golden", "modality": "speech", "speaker": 0, "stream_tokens": 2})");
  REQUIRE(c.read()->json["type"] == "skeleton");
  std::vector<serve::StreamFrame> frames;
  Json end, switched;
  std::thread reader([&] {
    while (auto m = c.read()) {
      if (m->binary) frames.push_back(m->frame);
      else if (m->json["type"] == "switched") switched = m->json;
      else if (m->json["type"] == "end") end = m->json;
    }
  });
  c.send_pcm(pcm.data(), half);
  // Another speaker from here on (the golden checkpoint has text and speech; a switch need not change the domain).
  c.send_text(R"({"type": "switch", "modality": "speech", "speaker": 1})");
  c.send_pcm(pcm.data() + half, pcm.size() - half);
  c.send_text(R"({"type": "end"})");
  reader.join();
  REQUIRE(end.is_object());
  REQUIRE(switched.is_object());
  CHECK(switched["modality"] == "speech");
  // Every frame of the audio came, in order, whatever the switch did to the windows.
  const int64_t expected = std::llround(pcm.size() / 16000.0 * 30.0);
  CHECK(static_cast<int64_t>(frames.size()) == expected);
  CHECK(end["frames"] == expected);
  for (size_t f = 0; f < frames.size(); ++f) CHECK(frames[f].index == f);
  // The switch is where the first half's whole tokens end; the root moves on from there without a jump.
  const int64_t at = switched["frame"].get<int64_t>();
  CHECK(at == std::llround(half / 16000.0 * 30.0) / 4 * 4);
  REQUIRE(at > 0);
  REQUIRE(at < expected);
  double step = 0;
  for (int k = 0; k < 3; ++k) step += std::pow(frames[at].translation[k] - frames[at - 1].translation[k], 2);
  CHECK(std::sqrt(step) < 0.2);  // metres in one frame

  // A switch to a signal the checkpoint lacks, or with a bad key, ends the stream with one error.
  for (const std::string& bad : {std::string(R"({"type": "switch", "modality": "music"})"),
                                 std::string(R"({"type": "switch", "modality": "speech", "speed": 2})")}) {
    serve::StreamClient k("127.0.0.1", s.port());
    k.send_text(R"({"type": "start", "modality": "speech"})");
    REQUIRE(k.read()->json["type"] == "skeleton");
    k.send_pcm(pcm.data(), 8000);
    k.send_text(bad);
    std::string error;
    while (auto m = k.read())
      if (!m->binary && m->json.value("type", "") == "error") error = m->json.value("error", "");
    CHECK_THAT(error, Contains(bad.find("speed") != std::string::npos ? "switch: speed: unknown key" : "music"));
    CHECK(k.close_code() == 1008);
  }
}

TEST_CASE("ude2-serve: SIGTERM lets the running job finish, refuses new work, and exits 0", "[serve]") {
  test::TempDir dir("serve-term");
  // posix_spawn, not fork + freopen: this process has threads, and only exec is safe in a forked child of one.
  const std::string log = dir.file("log"), program = test::program("ude2-serve"), work = dir.file("jobs");
  posix_spawn_file_actions_t io;
  posix_spawn_file_actions_init(&io);
  posix_spawn_file_actions_addopen(&io, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&io, 1, 2);
  std::vector<std::string> args = {"ude2-serve", "--checkpoint", kCheckpoint, "--listen", "127.0.0.1:0", "--threads",
                                   "1",          "--work-dir",   work};
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  pid_t pid = 0;
  REQUIRE(posix_spawn(&pid, program.c_str(), &io, nullptr, argv.data(), environ) == 0);
  posix_spawn_file_actions_destroy(&io);
  int port = 0;
  for (int i = 0; i < 600 && port == 0; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    const std::string text = fs::exists(log) ? fs::read_file(log) : "";
    const auto at = text.find("http://127.0.0.1:");
    if (at != std::string::npos && text.find('/', at + 17) != std::string::npos) port = std::stoi(text.substr(at + 17));
  }
  REQUIRE(port > 0);
  const auto job = serve::http_request("127.0.0.1", port, "POST", "/v1/generate",
                                       R"({"text": "a person runs", "seconds": 12, "num": 8})");
  REQUIRE(job.status == 202);
  while (serve::http_request("127.0.0.1", port, "GET", "/v1/jobs/" + job.json()["id"].get<std::string>())
             .json()["status"] == "queued")
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  kill(pid, SIGTERM);
  int status = 0;
  waitpid(pid, &status, 0);
  CHECK(WIFEXITED(status));
  CHECK(WEXITSTATUS(status) == 0);
  const std::string printed = fs::read_file(log);
  CHECK_THAT(printed, Contains("draining"));
  CHECK_THAT(printed, Contains("stopped (1 jobs done, 0 failed, 0 cancelled"));
}

TEST_CASE("ude2-serve under a bounded load: concurrent jobs and streams, every refusal a clean 503, nothing lost",
          "[serve]") {
  serve::ServeLimits limits;
  limits.queue = 4;
  limits.max_streams = 2;
  limits.max_connections = 24;
  Running s(limits);
  const int64_t before = rss_mb();
  const auto pcm = speech_pcm();
  constexpr int kRequests = 16, kStreams = 3, kFlood = 40;
  std::atomic<int> accepted{0}, refused{0}, other{0};
  std::vector<std::string> ids(kRequests);
  std::vector<std::thread> threads;
  for (int i = 0; i < kRequests; ++i)
    threads.emplace_back([&, i] {
      const auto a = s.post(R"({"text": "a person jumps", "seconds": 2, "seed": )" + std::to_string(i) + "}");
      if (a.status == 202) ++accepted, ids[i] = a.json()["id"];
      else if (a.status == 503 && a.json()["limit"] == "queue") ++refused;
      else ++other;
    });
  // Streams: all three ask before any audio; two are served to the end, one refused.
  std::vector<std::unique_ptr<serve::StreamClient>> clients;
  for (int i = 0; i < kStreams; ++i) {
    clients.push_back(std::make_unique<serve::StreamClient>("127.0.0.1", s.port()));
    clients.back()->send_text(R"({"type": "start", "modality": "speech"})");
  }
  // Every client's first answer before any audio flows, so no stream can end (and free its slot) before the third
  // one has been refused.
  std::atomic<int> streamed{0}, stream_refused{0};
  std::vector<serve::StreamClient*> served;
  for (auto& c : clients) {
    const auto first = c->read();
    if (first && first->json["type"] == "skeleton") served.push_back(c.get());
    else if (first && first->json["limit"] == "max_streams") ++stream_refused;
  }
  for (auto* k : served) {
    threads.emplace_back([&, k] {
      std::thread send([&] {
        for (size_t at = 0; at < pcm.size(); at += 3200)
          k->send_pcm(pcm.data() + at, std::min<size_t>(3200, pcm.size() - at));
        k->send_text(R"({"type": "end"})");
      });
      bool ended = false;
      while (auto m = k->read()) ended = ended || (!m->binary && m->json["type"] == "end");
      send.join();
      if (ended) ++streamed;
    });
  }
  // A flood of connections beyond max_connections: each answered (200, or 503 naming the limit).
  std::atomic<int> flood_ok{0}, flood_refused{0}, flood_other{0};
  for (int i = 0; i < kFlood; ++i)
    threads.emplace_back([&] {
      try {
        const auto a = s.get("/v1/models");
        if (a.status == 200) ++flood_ok;
        else if (a.status == 503 && a.json()["limit"] == "max_connections") ++flood_refused;
        else ++flood_other;
      } catch (const UserError&) {
        ++flood_other;
      }
    });
  for (auto& t : threads) t.join();
  int done = 0;
  for (const auto& id : ids)
    if (!id.empty() && s.wait(id)["status"] == "done") ++done;
  const int64_t after = rss_mb();
  WARN(fmt::format("load: {} generate requests: {} accepted (all done: {}), {} refused 503; {} streams: {} served, {} "
                   "refused; {} connections at once: {} answered 200, {} refused 503; RSS {} -> {} MB",
                   kRequests, accepted.load(), done, refused.load(), kStreams, streamed.load(), stream_refused.load(),
                   kFlood, flood_ok.load(), flood_refused.load(), before, after));
  CHECK(accepted + refused == kRequests);
  CHECK(other == 0);
  CHECK(accepted >= limits.queue);
  CHECK(done == accepted);
  CHECK(streamed == 2);
  CHECK(stream_refused == 1);
  CHECK(flood_other == 0);
  CHECK(flood_ok + flood_refused == kFlood);
  CHECK(after - before < 400);
  // Connections held open and silent up to the limit: the next one is answered 503 naming it, and once they go
  // the server answers again.
  {
    std::vector<std::unique_ptr<serve::StreamClient>> idle;
    try {  // upgraded, no start yet; the last ones may be refused while the flood's connections still close
      while (static_cast<int64_t>(idle.size()) < limits.max_connections)
        idle.push_back(std::make_unique<serve::StreamClient>("127.0.0.1", s.port()));
    } catch (const UserError&) {
    }
    const auto over = s.get("/v1/models");
    CHECK(over.status == 503);
    CHECK(over.json()["limit"] == "max_connections");
  }
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (s.get("/v1/health").status != 200 && std::chrono::steady_clock::now() < until)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  const Json h = s.get("/v1/health").json();
  CHECK(h["jobs"]["done"] == accepted.load());
  CHECK(h["jobs"]["refused"] == refused.load());
  CHECK(h["streams"]["open"] == 0);
}

TEST_CASE("ude2-serve's page in headless Chromium: a caption to a figure and a BVH; an upload's motion on its audio's "
          "clock; the microphone streams while the WAV plays",
          "[serve]") {
  if (!test::have_input(fs::exists("tests/web/node_modules/puppeteer-core") && fs::exists("/usr/bin/chromium") &&
                            test::run_command("node --version").status == 0,
                        "Node, tests/web/node_modules and Debian's chromium (scripts/setup.sh)"))
    return;
  Running s;
  // The screenshots stay as the test's artifacts.
  const std::string out = std::string(UDE2_BIN_DIR) + "/../test-artifacts/serve-page";
  std::filesystem::remove_all(out);
  fs::make_directories(out);
  // The fake microphone plays 6 s of speech once (PCM16, which Chromium's file capture reads).
  test::TempDir dir("serve-page");
  const std::string shared = test::shared_data();
  const std::string source = !shared.empty() ? shared + "/beat/2_scott_0_2_2.wav" : std::string(kSpeech);
  auto audio = io::decode_audio(source, io::kAudioRate).samples;
  audio = audio.narrow(0, 0, std::min<int64_t>(audio.size(0), 6 * io::kAudioRate)).contiguous();
  io::write_wav(dir.file("mic.wav"), audio, io::kAudioRate);
  const auto r = test::run_command(fmt::format("node tests/web/serve_page.mjs http://127.0.0.1:{}/ {} --wav {} --text "
                                               "'a person waves' 2>&1",
                                               s.port(), out, dir.file("mic.wav")));
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK_THAT(r.output, Contains("text:") && Contains("audio: the speech job's motion follows its audio") &&
                           Contains("mic: first frame after"));
  // The BVH the page's download link gave, read by ude2 as a user's tool would.
  const auto clip = io::read_bvh(out + "/text.bvh");
  CHECK(clip.num_frames() > 0);
  CHECK(clip.skeleton.num_joints() == Json::parse(s.get("/v1/models").body)["models"][0]["skeleton"]["joints"]);
  const Json result = Json::parse(fs::read_file(out + "/result.json"));
  INFO(result.dump());
  for (const char* png : {"text.png", "empty.png", "mic.png"}) CHECK(fs::exists(out + "/" + png));
  CHECK(result["mic"]["frames"].get<int64_t>() > 0);
}

TEST_CASE("ude2-serve against fuzzed requests: mutated headers and bodies get an HTTP answer or a close, never a crash",
          "[serve]") {
  serve::ServeLimits limits;
  limits.read_timeout_s = 0.3;  // a request cut short is answered 408 (or dropped) quickly
  Running s(limits);
  const std::string body = R"({"text": "a person waves", "seconds": 1, "formats": ["bvh"]})";
  const std::vector<std::string> seeds = {
      "POST /v1/generate HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: " +
          std::to_string(body.size()) + "\r\nConnection: close\r\n\r\n" + body,
      "GET /v1/models HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
      "POST /v1/generate HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b0undary\r\n"
      "Transfer-Encoding: chunked\r\nConnection: close\r\n\r\n10\r\n--b0undary\r\nCont\r\n0\r\n\r\n",
      "GET /v1/stream HTTP/1.1\r\nHost: x\r\nConnection: Upgrade\r\nUpgrade: websocket\r\nSec-WebSocket-Version: "
      "13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n\x81\x05hello",
  };
  std::mt19937 rng(7);
  int answered = 0, closed = 0;
  std::set<int> statuses;
  for (int i = 0; i < 240; ++i) {
    std::string r = seeds[static_cast<size_t>(i) % seeds.size()];
    const int edits = 1 + static_cast<int>(rng() % 6);
    for (int e = 0; e < edits && !r.empty(); ++e) {
      const size_t at = rng() % r.size();
      switch (rng() % 4) {
        case 0: r[at] = static_cast<char>(rng() % 256); break;      // a byte changed
        case 1: r.erase(at, 1 + rng() % 8); break;                  // bytes lost
        case 2: r.insert(at, r.substr(at, 1 + rng() % 40)); break;  // bytes repeated (a header twice, ...)
        default: r.resize(at); break;                               // cut short
      }
    }
    const std::string a = serve::raw_exchange("127.0.0.1", s.port(), r, 1.5);
    if (a.empty()) {
      ++closed;
      continue;
    }
    INFO(r);
    INFO(a.substr(0, 200));
    REQUIRE(a.rfind("HTTP/1.1 ", 0) == 0);
    const int status = std::stoi(a.substr(9, 3));
    statuses.insert(status);
    CHECK((status < 300 || (status >= 400 && status < 500) || status == 503));
    if (status >= 400) CHECK_THAT(a, Contains("{\"error\":"));
    ++answered;
  }
  std::string seen;
  for (int st : statuses) seen += std::to_string(st) + " ";
  WARN(fmt::format("fuzzed requests: 240 sent, {} answered (statuses {}), {} closed unanswered", answered, seen,
                   closed));
  CHECK(answered > 120);
  CHECK(s.get("/v1/health").json()["status"] == "ok");
}

TEST_CASE("ude2-serve from Python's standard library (scripts/serve_client.py, docs/serve.md): a job and a stream",
          "[serve]") {
  Running s;
  test::TempDir dir("serve-python");
  const std::string client = "/usr/bin/python3 scripts/serve_client.py http://127.0.0.1:" + std::to_string(s.port());
  auto r = test::run_command(client + " --text 'a person waves' --seconds 2 --out " + dir.path());
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK_THAT(r.output, Contains("sample_000.bvh: bvh, 60 frames") && Contains("sample_000.glb: glb, 60 frames"));
  CHECK(io::read_bvh(dir.file("sample_000.bvh")).num_frames() == 60);
  r = test::run_command(client + " --stream " + kSpeech + " --json " + dir.file("frames.json"));
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK_THAT(r.output, Contains("stream: ") && Contains(" frames in "));
  // Python's reading of the binary layout gives the frames the C++ client reads.
  const Json frames = Json::parse(fs::read_file(dir.file("frames.json")));
  serve::StreamClient c("127.0.0.1", s.port());
  c.send_text(R"({"type": "start", "modality": "speech", "seed": 1})");
  REQUIRE(c.read()->json["type"] == "skeleton");
  const auto pcm = speech_pcm();
  c.send_pcm(pcm.data(), pcm.size());
  c.send_text(R"({"type": "end"})");
  size_t n = 0;
  double worst = 0;
  while (auto m = c.read()) {
    if (!m->binary) continue;
    REQUIRE(n < frames["frames"].size());
    const Json& f = frames["frames"][n++];
    CHECK(f["index"] == m->frame.index);
    for (size_t k = 0; k < m->frame.quaternions.size(); ++k)
      worst = std::max(worst, std::abs(f["quaternions"][k].get<double>() - m->frame.quaternions[k]));
  }
  CHECK(n == frames["frames"].size());
  CHECK(n == 60);
  CHECK(worst == 0.0);
  r = test::run_command(client + " --checkpoint nope --text x");
  CHECK(r.status == 1);
  CHECK_THAT(r.output, Contains("checkpoint 'nope': not loaded (loaded: golden)"));
}
