// On-disk cache of audio front-end features, so a second epoch does not decode and analyse the audio again.
//
// Key: a 128-bit content hash of the audio file's bytes (two independent 64-bit FNV-1a variants; a renamed or
// copied file hits, an edited one misses) and a hash of the front end's resolved config (any option change
// misses). Entries are "<dir>/<content>-<config>.npz" (frames, fps, bpm, beats), written atomically; an
// unreadable entry counts as a miss and is rewritten.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <string>

#include "encoders/audio_features.h"

namespace ude2::encoders {

// 32 hex digits of the content hash of `bytes`.
std::string content_hash(const std::string& bytes);
// content_hash of a file's bytes, remembered per (path, size, modification time) for the life of the process,
// so the caches do not re-read every audio file each epoch only to find their entry.
std::string file_content_hash(const std::string& path);

class FeatureCache {
 public:
  explicit FeatureCache(std::string dir);  // the folder is created when missing
  // Features of `audio_path` under `options`: the cached entry, else compute() stored for next time.
  AudioFeatures get(const std::string& audio_path, const AudioFrontEndOptions& options,
                    const std::function<AudioFeatures()>& compute);
  // The entry's file name for this audio file and config.
  std::string entry(const std::string& audio_path, const AudioFrontEndOptions& options) const;
  const std::string& dir() const { return dir_; }
  int64_t hits() const { return hits_; }
  int64_t misses() const { return misses_; }

 private:
  std::string dir_;
  std::atomic<int64_t> hits_{0}, misses_{0};
};

}  // namespace ude2::encoders
