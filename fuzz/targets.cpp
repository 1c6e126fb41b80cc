#include "targets.h"

#include <signal.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <stdexcept>

#include "core/checkpoint.h"
#include "core/config.h"
#include "core/error.h"
#include "core/fs.h"
#include "encoders/clip_bpe.h"
#include "io/audio.h"
#include "io/bvh.h"
#include "io/gltf.h"
#include "io/npy.h"
#include "io/pickle.h"
#include "io/textgrid.h"
#include "io/torch_file.h"
#include "io/yaml.h"
#include "serve/request.h"
#include "train/options.h"

namespace ude2::fuzz {

namespace {
std::string scratch_root() { return fs::is_directory("/dev/shm") ? "/dev/shm" : "/tmp"; }
}  // namespace

int remove_stale_scratch() {
  int removed = 0;
  std::error_code ec;
  const std::string prefix = "ude2-fuzz-";
  for (const auto& e : std::filesystem::directory_iterator(scratch_root(), ec)) {
    const std::string name = e.path().filename().string();
    if (name.rfind(prefix, 0) != 0) continue;
    const std::string digits = name.substr(prefix.size());
    if (digits.empty() || digits.find_first_not_of("0123456789") != std::string::npos) continue;
    const long pid = std::strtol(digits.c_str(), nullptr, 10);
    if (pid <= 0 || pid == ::getpid()) continue;
    if (::kill(static_cast<pid_t>(pid), 0) == 0 || errno == EPERM) continue;  // alive
    std::filesystem::remove_all(e.path(), ec);
    if (!ec) ++removed;
  }
  return removed;
}

namespace {

using namespace ude2::io;

// This process's scratch directory, removed when it exits normally.
void remove_own_scratch() {
  std::error_code ec;
  std::filesystem::remove_all(scratch_root() + "/ude2-fuzz-" + std::to_string(::getpid()), ec);
}

// The parsers that read a path get the input as a file of their extension in a directory of this process: made at
// the first use, after the directories of dead processes (a crash, a kill) are swept, and removed at exit.
std::string as_file(const std::string& bytes, const std::string& name) {
  static const std::string dir = [] {
    remove_stale_scratch();
    std::string d = scratch_root() + "/ude2-fuzz-" + std::to_string(::getpid());
    fs::make_directories(d);
    std::atexit(remove_own_scratch);
    return d;
  }();
  const std::string path = dir + "/" + name;
  std::ofstream(path, std::ios::binary | std::ios::trunc)
      .write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  return path;
}

void bvh(const std::string& in) {
  const BvhData data = parse_bvh(in, "fuzz.bvh");
  bvh_to_clip(data, "fuzz");
}

void npy(const std::string& in) {
  const NpyArray a = decode_npy(in, "fuzz.npy");
  (void)a;
}

void npz(const std::string& in) { read_npz_arrays(as_file(in, "fuzz.npz")); }

void pickle(const std::string& in) { parse_pickle(in, "fuzz.pkl"); }

void audio(const std::string& in) { decode_audio(as_file(in, "fuzz.wav"), kAudioRate); }

void textgrid(const std::string& in) { words(parse_textgrid(in, "fuzz.TextGrid")); }

void config_file(const std::string& in) {
  // The first line is a --set override, the rest the config file.
  const size_t nl = in.find('\n');
  const std::string assignment = in.substr(0, nl == std::string::npos ? in.size() : nl);
  config::Document doc =
      config::load(as_file(nl == std::string::npos ? std::string("{}") : in.substr(nl + 1), "fuzz.json"));
  if (assignment.find('=') != std::string::npos) config::apply_override(doc, assignment);
  config::parse<ExperimentConfig>(doc);
}

void checkpoint_state(const std::string& in) {
  const Json j = config::parse_json(in, "state.json");
  state_from_json(j, "state.json");
}

void yaml(const std::string& in) { parse_yaml(in, "fuzz.yaml"); }

void torch_file(const std::string& in) { read_torch_file(as_file(in, "fuzz.pth")); }

void gltf(const std::string& in) { read_gltf(as_file(in, "fuzz.glb")); }

void serve_request(const std::string& in) {
  // The first line is the Content-Type, the rest the body of POST /v1/generate. A refusal (HttpError, a 4xx) is
  // the expected outcome of a bad request.
  const size_t nl = in.find('\n');
  try {
    serve::parse_generate_request(in.substr(0, nl), nl == std::string::npos ? "" : in.substr(nl + 1), {});
  } catch (const serve::HttpError& e) {
    if (e.status < 400 || e.status >= 500) throw;
    throw UserError(e.what());
  }
}

void clip_vocab(const std::string& in) { encoders::ClipTokenizer tokenizer(as_file(in, "vocab.txt.gz")); }

void clip_text(const std::string& in) {
  // CLIP's own vocabulary (../shared/data/clip), loaded once; the input is a caption.
  static const auto tokenizer = std::make_unique<encoders::ClipTokenizer>(encoders::default_clip_vocab());
  const auto ids = tokenizer->tokenize(in);
  tokenizer->decode(ids);
}

struct Target {
  const char* name;
  void (*run)(const std::string&);
};

// clang-format off: three targets a row
constexpr Target kTargets[] = {
    {"bvh", bvh},
    {"npy", npy},
    {"npz", npz},
    {"pickle", pickle},
    {"audio", audio},
    {"textgrid", textgrid},
    {"config", config_file},
    {"checkpoint_state", checkpoint_state},
    {"clip_vocab", clip_vocab},
    {"clip_text", clip_text},
    {"yaml", yaml},
    {"torch_file", torch_file},
    {"gltf", gltf},
    {"serve_request", serve_request},
};
// clang-format on

}  // namespace

const std::vector<std::string>& target_names() {
  static const std::vector<std::string> names = [] {
    std::vector<std::string> v;
    for (const auto& t : kTargets) v.push_back(t.name);
    return v;
  }();
  return names;
}

bool run_one(const std::string& target, const uint8_t* data, size_t size, std::string* refusal) {
  for (const auto& t : kTargets) {
    if (target != t.name) continue;
    try {
      t.run(std::string(reinterpret_cast<const char*>(data), size));
    } catch (const UserError& e) {
      // the input's fault, reported as it should be
      if (refusal) *refusal = e.what();
      return false;
    }
    return true;
  }
  throw std::invalid_argument("fuzz target '" + target + "': unknown");
}

}  // namespace ude2::fuzz
