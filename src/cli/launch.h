// ude2-train --nproc N: start N local workers of this very command, torchrun style (RANK, WORLD_SIZE,
// LOCAL_RANK, LOCAL_WORLD_SIZE, MASTER_ADDR, MASTER_PORT in their environment), and supervise them.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace ude2::cli {

// True when this process is a rank of a data parallel job (WORLD_SIZE set: torchrun, or --nproc's workers).
bool inside_job();

// How many local workers a run starts, the one decision of ude2-train and of its needs: `requested` (--nproc; 0
// when not given), else the config's run.nproc; inside a job always 1 (this process is one rank, and run.nproc
// means nothing there). A value <= 1 means: train in this process. UserError for --nproc > 1 inside a job.
int local_workers(int requested, int64_t config_nproc);

// The arguments without "--nproc N" / "--nproc=N".
std::vector<std::string> without_nproc(int argc, char** argv);

// Run `args` (args[0] is replaced by this executable) as `nproc` workers on this machine. Output goes where
// this process's goes. SIGTERM is passed on (SIGINT from a terminal reaches them as a group already). When
// one worker fails, the others get `grace_s` seconds to fail on their own (their collectives time out or see
// the closed sockets), then SIGKILL. Returns the first failing worker's status (128 + signal when one was
// killed), else 0.
int launch_local(int nproc, const std::vector<std::string>& args, double grace_s);

// Train the config at `config_path` with `nproc` local workers and no needs of its own (they are built):
// "ude2-train --config PATH --skip-needs" under launch_local. A failing worker's status comes back as the
// exception the programs map to it again (2 UserError, 3 DivergedError, 4 DistributedError, 130/143
// InterruptedError, else std::runtime_error), each naming the config; the workers printed their own errors.
void train_with_workers(int nproc, const std::string& config_path, double grace_s);

}  // namespace ude2::cli
