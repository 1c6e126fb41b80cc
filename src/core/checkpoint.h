// Checkpoints: one directory each, <run>/checkpoints/step-00001234/, holding model.pt, optimizer.pt,
// state.json (format version, step, epoch, stage, RNG state, best metric, and the size and SHA-256 of every
// other file) and config.json, plus any files a task adds. A checkpoint is written under a temporary name
// (.tmp-step-*), each file flushed to the disk, and renamed into place, so a crash mid-write leaves the previous
// checkpoint as the latest loadable one; pruning renames a checkpoint out of the way (.del-step-*) before it
// deletes it, so a crash mid-prune never leaves a step-* directory without its files.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "core/config.h"

namespace torch::nn {
class Module;
}
namespace torch::serialize {
class OutputArchive;
}

namespace ude2 {

constexpr int kCheckpointFormat = 1;

struct CheckpointState {
  int format_version = kCheckpointFormat;  // layout version of this directory
  int64_t step = 0;                        // optimizer steps taken
  int64_t epoch = 0;                       // epoch the next step belongs to
  int64_t step_in_epoch = 0;               // steps already taken within that epoch
  std::string stage;                       // curriculum stage ("" when not staged)
  std::string kind;                        // model kind (task) that wrote it
  std::string rng;                         // base64 of torch's CPU generator state (rank 0's)
  int world_size = 1;                      // data parallel processes that wrote it
  std::vector<std::string> rank_rngs;      // base64 generator states of ranks 1 .. world_size - 1
  std::string best_metric;                 // metric tracked for the best checkpoint ("" for none)
  double best_value = 0.0;                 // its best value so far (valid when best_step >= 0)
  int64_t best_step = -1;                  // step of the best checkpoint (-1: none yet)
  int64_t validated_step = -1;             // step of the last validation (its rows are in metrics.jsonl)
  std::string reason;                      // why it was written: periodic, final, SIGINT, ...
  Json task = Json::object();              // task-specific state
  struct FileDigest {
    uint64_t bytes = 0;
    std::string sha256;
  };
  std::map<std::string, FileDigest> files;  // every other file of the checkpoint, by relative path (written by save)
};

Json to_json(const CheckpointState& s);
CheckpointState state_from_json(const Json& j, const std::string& where);

class CheckpointStore {
 public:
  explicit CheckpointStore(std::string run_dir);

  // Write a checkpoint for `state.step`: `write_files(dir)` fills the temporary directory (model.pt,
  // optimizer.pt, ...); state.json and config.json are written last; then the directory is renamed
  // into place. Returns the final path. On an exception nothing is left behind.
  std::string save(const CheckpointState& state, const Json& config,
                   const std::function<void(const std::string& dir)>& write_files);

  // Complete checkpoints, oldest first.
  std::vector<std::string> list() const;
  std::optional<std::string> latest() const;
  // Delete all but the newest `keep_last` and the one at `best_step` (each renamed to .del-* first).
  void prune(int64_t keep_last, int64_t best_step);
  // Remove what a crash of this store's writer left (call it holding the run directory's lock, so nothing
  // else is writing): .tmp-step-* and .del-step-* directories, step-* directories without state.json (a
  // deletion by an older ude2 cut short), and "*.tmp-<pid>" files of the run directory. A step's .old-* copy
  // (a checkpoint replaced by one of the same step) goes back into place when the replacement is missing.
  // Returns what it removed or restored, for the log.
  std::vector<std::string> clean_temporaries();

  // Rename a corrupt checkpoint out of the store (to corrupt-step-<8 digits>-<pid>, which list() and pruning never
  // see and clean_temporaries() leaves alone), so that it is neither counted as kept nor named as the latest.
  // Returns the new path.
  std::string move_aside(const std::string& checkpoint_dir);

  std::string dir() const { return dir_; }
  static std::string name_for(int64_t step);

 private:
  std::string dir_;
};

// Read state.json of a checkpoint directory, refusing newer format versions.
CheckpointState read_checkpoint_state(const std::string& checkpoint_dir);
// read_checkpoint_state, then every file listed in it checked for its size and SHA-256: a UserError naming the
// first file that is missing, truncated or altered. (A checkpoint of an older ude2 lists no files: only its
// state is checked, and a warning naming the checkpoint says so, once per checkpoint and process.)
CheckpointState verify_checkpoint(const std::string& checkpoint_dir);
Json read_checkpoint_config(const std::string& checkpoint_dir);

// A checkpoint directory from a path that is either a checkpoint or a run directory
// (`which`: "latest" or "best"), verified (verify_checkpoint). UserError when there is none or it is corrupt.
std::string resolve_checkpoint(const std::string& path, const std::string& which = "latest");

// A torch archive written atomically (fs::AtomicWriter): a full disk is "<path>: no space left on device" and
// leaves `path` as it was. (OutputArchive::save_to(path) aborts the process there: its writer throws from a
// destructor.)
void save_archive(torch::serialize::OutputArchive& archive, const std::string& path);

// A module's parameters and buffers as model.pt (torch archive), and back; UserError naming the file on failure.
void save_module(torch::nn::Module& m, const std::string& path);
void load_module(torch::nn::Module& m, const std::string& path);

}  // namespace ude2
