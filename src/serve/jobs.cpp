#include "serve/jobs.h"

#include <algorithm>
#include <filesystem>
#include <random>

#include <fmt/format.h>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "data/dataset.h"
#include "io/audio.h"
#include "io/motion_file.h"
#include "render/video.h"

namespace ude2::serve {

namespace {

using Clock = std::chrono::steady_clock;

std::string join(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += (s.empty() ? "" : ", ") + x;
  return s;
}

// 16 random hex digits: a job's id, not guessable from another's.
std::string new_id() {
  static std::mutex m;
  static std::mt19937_64 rng{std::random_device{}()};
  std::lock_guard<std::mutex> lock(m);
  return fmt::format("{:016x}", rng());
}

// What a running job's progress callback throws when the job was cancelled.
struct Cancelled {};

double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

}  // namespace

// ---- models

std::unique_lock<std::mutex> ModelLock::stream() {
  ++waiting_;
  std::unique_lock<std::mutex> held(mutex_);
  --waiting_;
  done_.notify_all();
  return held;
}

void ModelLock::yield(std::unique_lock<std::mutex>& held) {
  if (!streams_first || waiting_ == 0) return;
  // Unlocked while waiting: each waiting stream takes its window, then the job goes on.
  done_.wait(held, [&] { return waiting_ == 0; });
}

Json ServedModel::describe() const {
  Json formats = Json::array();
  for (const auto& [f, ext] : job_formats()) {
    if (f == "smplx") {
      try {  // SMPL-X files need the SMPL-X joints on every domain's skeleton
        for (const auto& d : loaded.domains) io::smplx_joint_order(skeleton(d), name);
      } catch (const UserError&) {
        continue;
      }
    }
    formats.push_back(f);
  }
  const auto& s = skeleton(loaded.domains.front());
  return {{"name", name},
          {"step", loaded.step},
          {"domains", loaded.domains},
          {"speakers", loaded.options.generator.encoder.num_speakers},
          {"skeleton", {{"name", s.name}, {"joints", s.num_joints()}, {"fps", model.fps}}},
          {"formats", formats}};
}

const Skeleton& ServedModel::skeleton(const std::string& domain) const {
  for (const auto& [part, d] : model.tokenizers->keys())
    if (d == domain) return model.tokenizers->at(part, d).skeleton();
  throw HttpError(400, "modality " + quote(domain) + ": model " + quote(name) + " does not generate it");
}

void ServedModel::require(const std::string& modality) const {
  if (std::find(loaded.domains.begin(), loaded.domains.end(), modality) == loaded.domains.end())
    throw HttpError(400,
                    "modality " + quote(modality) + ": model " + quote(name) + " generates " + join(loaded.domains));
}

int64_t ServedModel::speaker(const std::string& modality, int64_t asked) const {
  const int64_t speakers = loaded.options.generator.encoder.num_speakers;
  if (modality != "speech" || speakers == 0) {
    if (asked >= 0)
      throw HttpError(400, "speaker " + std::to_string(asked) + ": model " + quote(name) + " has no speaker ids for " +
                               modality);
    return -1;
  }
  if (asked >= speakers)
    throw HttpError(400, "speaker " + std::to_string(asked) + ": model " + quote(name) + " has speakers 0.." +
                             std::to_string(speakers - 1));
  return std::max<int64_t>(0, asked);
}

ModelSet::ModelSet(const std::vector<std::string>& checkpoints, bool streams_first) {
  for (const auto& spec : checkpoints) {
    const auto eq = spec.find('=');
    std::string dir = eq == std::string::npos ? spec : spec.substr(eq + 1);
    // Unnamed: the run directory's name (runs/stage3_speech, or runs/stage3_speech/checkpoints/step-00000400).
    auto path = std::filesystem::path(dir).lexically_normal();
    if (path.filename().empty()) path = path.parent_path();
    if (path.parent_path().filename() == "checkpoints") path = path.parent_path().parent_path();
    std::string name = eq == std::string::npos ? path.filename().string() : spec.substr(0, eq);
    if (!safe_name(name))
      throw UserError("--checkpoint " + spec + ": the name " + quote(name) +
                      " is not 1-128 of [A-Za-z0-9._-] (give one: NAME=DIR)");
    for (const auto& m : models_)
      if (m->name == name) throw UserError("--checkpoint " + spec + ": a second model named " + quote(name));
    auto m = std::make_unique<ServedModel>();
    m->name = name;
    m->loaded = generator::load_generator(dir);
    m->loaded.model->eval();
    m->model = generator::synthesis_model(m->loaded);
    m->lock.streams_first = streams_first;
    m->options = generator::synthesis_options_from(m->loaded.config.value("sample", Json::object()),
                                                   m->loaded.checkpoint + "/config.json: sample");
    models_.push_back(std::move(m));
  }
  if (models_.empty()) throw UserError("--checkpoint: at least one generator checkpoint is required");
}

ServedModel& ModelSet::find(const std::string& name) {
  if (name.empty()) return *models_.front();
  std::vector<std::string> names;
  for (auto& m : models_) {
    if (m->name == name) return *m;
    names.push_back(m->name);
  }
  throw HttpError(404, "checkpoint " + quote(name) + ": not loaded (loaded: " + join(names) + ")");
}

Json ModelSet::describe() const {
  Json models = Json::array();
  for (const auto& m : models_) models.push_back(m->describe());
  return {{"models", models}};
}

generator::SynthesisOptions request_options(const ServedModel& m, const Json& sampling, int64_t seed, int64_t num,
                                            double seconds) {
  Json s = sampling;
  s["seed"] = seed;
  s["num_samples"] = num;
  s["seconds"] = seconds;
  try {
    return generator::synthesis_options_from(s, "sampling", m.options, /*strict=*/true);
  } catch (const UserError& e) {
    throw HttpError(400, e.what());
  }
}

// ---- jobs

struct JobQueue::Job {
  std::string id, dir;
  GenerateRequest request;
  ServedModel* model = nullptr;
  Condition condition;
  int64_t speaker = -1;
  std::string status = "queued";
  double progress = 0;
  std::string error;
  Json files = Json::array();
  std::string audio;  // the uploaded file's name in `dir`
  Clock::time_point created = Clock::now(), started, ended;
  std::atomic<bool> cancel{false};
  bool finished() const { return status == "done" || status == "failed" || status == "cancelled"; }
};

JobQueue::JobQueue(ModelSet& models, const ServeLimits& limits, const std::string& work_dir)
    : models_(models), limits_(limits), work_dir_(work_dir) {
  fs::make_directories(work_dir_);
  for (int64_t i = 0; i < limits_.workers; ++i) workers_.emplace_back([this] { work(); });
  sweeper_ = std::thread([this] { sweep(); });
}

JobQueue::~JobQueue() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stopping_ = true;
    for (auto& [id, job] : jobs_) job->cancel = true;
  }
  wake_.notify_all();
  ended_.notify_all();
  for (auto& w : workers_) w.join();
  sweeper_.join();
  for (auto& [id, job] : jobs_) std::filesystem::remove_all(job->dir);
}

Json JobQueue::submit(GenerateRequest r) {
  auto job = std::make_shared<Job>();
  job->model = &models_.find(r.checkpoint);
  auto& m = *job->model;
  m.require(r.modality);
  job->speaker = m.speaker(r.modality, r.speaker);
  for (const auto& f : r.formats)  // UserError, a 400: "formats: smplx: model 'x': skeleton 'smpl24' is not SMPL-X ..."
    if (f == "smplx") io::smplx_joint_order(m.skeleton(r.modality), "formats: smplx: model " + quote(m.name));
  request_options(m, r.sampling, r.seed, r.num, r.seconds);  // a bad sampling value is refused now
  // Text of a fixed length is one pass: it must fit the decoder's positions (audio slides windows over any length).
  const int64_t max_tokens = m.loaded.options.generator.decoder.max_tokens;
  const double max_text_s = static_cast<double>(max_tokens * m.model.frames_per_token) / m.model.fps;
  if (r.modality == "text" && r.seconds > max_text_s + 1e-9)
    throw HttpError(400, fmt::format("seconds: {:g} s of text is more than model {}'s {} tokens ({:g} s) in one pass",
                                     r.seconds, quote(m.name), max_tokens, max_text_s));
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (draining_ || stopping_) throw HttpError(503, "the server is shutting down", "draining");
    if (counts_.queued + counts_.running >= limits_.queue) {
      ++counts_.refused;
      throw HttpError(
          503, fmt::format("{} jobs are queued or running, the limit (limits.queue); try again later", limits_.queue),
          "queue");
    }
  }
  job->id = new_id();
  job->dir = fs::join(work_dir_, job->id);
  fs::make_directories(job->dir);
  Condition& c = job->condition;
  c.domain = parse_domain(r.modality, "modality");
  c.speaker = job->speaker;
  try {
    if (r.modality == "text") {
      c.captions.push_back(Caption{r.text, "", 0.0, 0.0});
    } else {
      job->audio = "input" + r.audio_ext;
      const std::string path = fs::join(job->dir, job->audio);
      fs::write_file_atomic(path, r.audio);
      try {
        c.waveform = io::decode_audio(path, io::kAudioRate).samples;
      } catch (const UserError& e) {
        std::string what = e.what();
        if (what.rfind(path, 0) == 0) what = what.substr(path.size());  // no server path in an answer
        throw HttpError(400, "audio" + what);
      }
      const double duration = c.waveform.size(0) / static_cast<double>(io::kAudioRate);
      if (c.waveform.size(0) == 0) throw HttpError(400, "audio: no samples");
      if (duration > limits_.max_audio_seconds)
        throw HttpError(413,
                        fmt::format("audio: {:.1f} s, over the limit of {:g} s (limits.max_audio_seconds)", duration,
                                    limits_.max_audio_seconds),
                        "max_audio_seconds");
      if (r.seconds > duration + 1e-9)
        throw HttpError(400, fmt::format("seconds: {:g} s is longer than the audio ({:.2f} s)", r.seconds, duration));
      if (r.seconds == 0 && duration > limits_.max_seconds)
        throw HttpError(413,
                        fmt::format("audio: {:.1f} s of motion, over the limit of {:g} s (limits.max_seconds; ask for "
                                    "fewer seconds)",
                                    duration, limits_.max_seconds),
                        "max_seconds");
      c.audio_path = path;
    }
  } catch (...) {
    std::filesystem::remove_all(job->dir);
    throw;
  }
  r.audio.clear();  // on disk now
  job->request = std::move(r);
  int64_t position = 0;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (draining_ || stopping_ || counts_.queued + counts_.running >= limits_.queue) {
      std::filesystem::remove_all(job->dir);
      ++counts_.refused;
      throw HttpError(503, "the queue filled while the request was read (limits.queue); try again later", "queue");
    }
    position = counts_.queued + counts_.running;  // jobs ahead of it
    queue_.push_back(job);
    jobs_[job->id] = job;
    ++counts_.queued;
    ++counts_.submitted;
  }
  wake_.notify_one();
  return {{"id", job->id}, {"status", "queued"}, {"position", position}, {"url", "/v1/jobs/" + job->id}};
}

Json JobQueue::describe(const Job& j) const {
  Json out{{"id", j.id},
           {"status", j.status},
           {"progress", j.progress},
           {"checkpoint", j.model->name},
           {"modality", j.request.modality},
           {"samples", j.request.num},
           {"fps", j.model->model.fps},
           {"files", j.files}};
  if (!j.error.empty()) out["error"] = j.error;
  if (!j.audio.empty()) out["audio"] = "/v1/jobs/" + j.id + "/files/" + j.audio;
  if (j.status != "queued" && j.started != Clock::time_point{})
    out["took_s"] = std::chrono::duration<double>((j.finished() ? j.ended : Clock::now()) - j.started).count();
  if (j.finished()) out["expires_in_s"] = std::max(0.0, limits_.job_ttl_s - seconds_since(j.ended));
  return out;
}

Json JobQueue::status(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  const auto it = jobs_.find(id);
  if (it == jobs_.end()) throw HttpError(404, "job " + quote(id) + ": unknown or expired");
  return describe(*it->second);
}

Json JobQueue::cancel(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  const auto it = jobs_.find(id);
  if (it == jobs_.end()) throw HttpError(404, "job " + quote(id) + ": unknown or expired");
  auto job = it->second;
  if (job->status == "queued") {
    queue_.erase(std::remove(queue_.begin(), queue_.end(), job), queue_.end());
    job->status = "cancelled";
    job->ended = Clock::now();
    --counts_.queued;
    ++counts_.cancelled;
    finished_.push_back(id);
    std::filesystem::remove_all(job->dir);
    ended_.notify_all();
  } else if (job->status == "running") {
    job->cancel = true;
  } else {
    Json out = describe(*job);
    out["status"] = "deleted";
    std::filesystem::remove_all(job->dir);
    jobs_.erase(it);
    return out;
  }
  return describe(*job);
}

std::string JobQueue::file(const std::string& id, const std::string& name) {
  std::lock_guard<std::mutex> lock(mutex_);
  const auto it = jobs_.find(id);
  if (it == jobs_.end()) throw HttpError(404, "job " + quote(id) + ": unknown or expired");
  const auto& j = *it->second;
  bool listed = !j.audio.empty() && name == j.audio;
  for (const auto& f : j.files) listed = listed || f.value("name", "") == name;
  if (!listed) throw HttpError(404, "job " + quote(id) + ": no file " + quote(name));
  return fs::join(j.dir, name);
}

JobCounts JobQueue::counts() {
  std::lock_guard<std::mutex> lock(mutex_);
  return counts_;
}

bool JobQueue::drain(double timeout_s) {
  std::unique_lock<std::mutex> lock(mutex_);
  draining_ = true;
  return ended_.wait_for(lock, std::chrono::duration<double>(timeout_s),
                         [&] { return counts_.queued + counts_.running == 0; });
}

void JobQueue::work() {
  runtime::use_threads_here();
  for (;;) {
    std::shared_ptr<Job> job;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      wake_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (stopping_) return;
      job = queue_.front();
      queue_.pop_front();
      job->status = "running";
      job->started = Clock::now();
      --counts_.queued;
      ++counts_.running;
    }
    std::string status = "done", error;
    try {
      run(*job);
    } catch (const Cancelled&) {
      status = "cancelled";
    } catch (const std::exception& e) {
      status = "failed";
      error = e.what();
      log::warn("serve", "job {} failed: {}", job->id, error);
    }
    std::lock_guard<std::mutex> lock(mutex_);
    job->status = status;
    job->error = error;
    job->ended = Clock::now();
    if (status == "done") job->progress = 1.0;
    if (status == "cancelled") {
      job->files = Json::array();
      std::filesystem::remove_all(job->dir);
    }
    --counts_.running;
    ++(status == "done" ? counts_.done : status == "failed" ? counts_.failed : counts_.cancelled);
    finished_.push_back(job->id);
    ended_.notify_all();
  }
}

void JobQueue::run(Job& job) {
  auto& m = *job.model;
  const auto& r = job.request;
  auto o = request_options(m, r.sampling, r.seed, r.num, r.seconds);
  generator::SynthesisResult result;
  {
    auto held = m.lock.job();
    o.progress = [&](double share) {
      if (job.cancel) throw Cancelled{};
      {
        std::lock_guard<std::mutex> lock(mutex_);
        job.progress = 0.8 * share;
      }
      m.lock.yield(held);  // a stream's next window first
    };
    if (job.cancel) throw Cancelled{};
    torch::NoGradGuard no_grad;
    result = generator::synthesize(m.model, job.condition, r.modality, o);
  }
  const std::string caption = r.modality == "text" ? r.text : r.modality + ": " + job.audio;
  const size_t total = result.clips.size() * r.formats.size();
  size_t written = 0;
  for (size_t i = 0; i < result.clips.size(); ++i) {
    for (const auto& format : r.formats) {
      if (job.cancel) throw Cancelled{};
      std::string ext;
      for (const auto& [f, e] : job_formats())
        if (f == format) ext = e;
      const std::string name = fmt::format("sample_{:03d}{}", i, ext);
      const std::string path = fs::join(job.dir, name);
      if (format == "mp4")
        render::write_video({{result.clips[i], "", caption}}, path, job.condition.audio_path, render::VideoOptions{});
      else generator::write_motion(path, result.clips[i], {r.text, job.audio});
      std::lock_guard<std::mutex> lock(mutex_);
      job.files.push_back({{"sample", i},
                           {"format", format},
                           {"name", name},
                           {"url", "/v1/jobs/" + job.id + "/files/" + name},
                           {"bytes", static_cast<int64_t>(std::filesystem::file_size(path))},
                           {"frames", result.clips[i].num_frames()}});
      job.progress = 0.8 + 0.2 * static_cast<double>(++written) / total;
    }
  }
}

void JobQueue::sweep() {
  std::unique_lock<std::mutex> lock(mutex_);
  while (!stopping_) {
    ended_.wait_for(lock, std::chrono::milliseconds(500));
    // Expired, or beyond the number kept: the oldest finished first.
    while (!finished_.empty()) {
      const auto it = jobs_.find(finished_.front());
      if (it == jobs_.end()) {
        finished_.pop_front();
        continue;
      }
      const bool expired = seconds_since(it->second->ended) >= limits_.job_ttl_s;
      if (!expired && static_cast<int64_t>(finished_.size()) <= limits_.jobs_kept) break;
      std::filesystem::remove_all(it->second->dir);
      jobs_.erase(it);
      finished_.pop_front();
    }
  }
}

}  // namespace ude2::serve
