// ude2-serve's models and jobs. The models are the checkpoints loaded at start (a request names one of them, never a
// path). A job is one POST /v1/generate: checked when it is submitted (the model, its domains and speakers, the
// formats its skeleton can hold, the audio's length), queued in a bounded queue, run by a fixed number of workers,
// its files written into a directory of its own, and deleted with them a time-to-live after it ended.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "core/config.h"
#include "generator/synthesis.h"
#include "generator/unified.h"
#include "serve/request.h"

namespace ude2::serve {

// Who generates on a model, one at a time: a stream's window, or a job between two of its windows (or samples).
// With `streams_first`, a job yields to the streams waiting at each window, so a stream waits for at most one of
// the job's windows instead of its whole generation; otherwise the mutex decides (first come, mostly).
class ModelLock {
 public:
  std::unique_lock<std::mutex> stream();
  std::unique_lock<std::mutex> job() { return std::unique_lock<std::mutex>(mutex_); }
  // A job holding `held` between windows: lets the waiting streams go first (with streams_first).
  void yield(std::unique_lock<std::mutex>& held);
  bool streams_first = true;

 private:
  std::mutex mutex_;
  std::condition_variable done_;
  std::atomic<int> waiting_{0};
};

// A loaded checkpoint.
struct ServedModel {
  std::string name;  // what requests call it
  generator::LoadedGenerator loaded;
  generator::SynthesisModel model;      // refers to `loaded`
  generator::SynthesisOptions options;  // the checkpoint's sample section
  ModelLock lock;
  // {name, step, domains, speakers, skeleton: {name, joints, fps}, formats}
  Json describe() const;
  // The skeleton its domain's clips are on (the tokenizers').
  const Skeleton& skeleton(const std::string& domain) const;
  // The speaker a request gets (-1 asks for the default: 0 for speech with speakers), checked: HttpError 400.
  int64_t speaker(const std::string& modality, int64_t asked) const;
  // HttpError 400 unless the model generates `modality`.
  void require(const std::string& modality) const;
};

class ModelSet {
 public:
  // "NAME=DIR" or "DIR" (named after the run directory); UserError for a duplicate name or a checkpoint that fails
  // to load.
  // `streams_first`: each model's ModelLock policy (limits.streams_first).
  explicit ModelSet(const std::vector<std::string>& checkpoints, bool streams_first = true);
  // `name` ("" = the first); HttpError 404 naming the loaded ones otherwise.
  ServedModel& find(const std::string& name);
  Json describe() const;
  size_t size() const { return models_.size(); }

 private:
  std::vector<std::unique_ptr<ServedModel>> models_;
};

// The sampling of a request over a model's sample section (the keys ude2-generate's flags set). HttpError 400 for a
// bad value.
generator::SynthesisOptions request_options(const ServedModel& m, const Json& sampling, int64_t seed, int64_t num,
                                            double seconds);

struct JobCounts {
  int64_t queued = 0, running = 0, done = 0, failed = 0, cancelled = 0, submitted = 0, refused = 0;
};

class JobQueue {
 public:
  // Jobs' directories under `work_dir` (made if missing). Starts limits.workers workers and the sweeper.
  JobQueue(ModelSet& models, const ServeLimits& limits, const std::string& work_dir);
  ~JobQueue();  // stops the workers (a running job ends at its next window) and removes the jobs' files

  // 202's body: {id, status: queued, position}. HttpError: 503 with the queue full (limits.queue), 404 an unknown
  // model, 400 a modality, speaker or format the model cannot do, 400/415 audio that does not decode, 413 audio over
  // limits.max_audio_seconds; nothing is left behind by a refused job.
  Json submit(GenerateRequest request);
  // GET /v1/jobs/{id}. HttpError 404 for an unknown or expired job.
  Json status(const std::string& id);
  // DELETE /v1/jobs/{id}: a queued job is cancelled at once, a running one at its next window or sample; a finished
  // one is removed with its files. Returns its status.
  Json cancel(const std::string& id);
  // The path of one of a job's files (by its name in the status). HttpError 404 otherwise.
  std::string file(const std::string& id, const std::string& name);
  // SIGTERM: no new job; wait up to `timeout_s` for the queued and running ones. True when they all ended.
  bool drain(double timeout_s);
  JobCounts counts();

 private:
  struct Job;
  void work();
  void run(Job& job);
  void sweep();
  Json describe(const Job& job) const;

  ModelSet& models_;
  ServeLimits limits_;
  std::string work_dir_;
  std::mutex mutex_;
  std::condition_variable wake_, ended_;
  std::map<std::string, std::shared_ptr<Job>> jobs_;
  std::deque<std::shared_ptr<Job>> queue_;
  std::deque<std::string> finished_;  // ids in the order they ended
  JobCounts counts_;
  bool stopping_ = false, draining_ = false;
  std::vector<std::thread> workers_;
  std::thread sweeper_;
};

}  // namespace ude2::serve
