// Data parallel training on torch.distributed's c10d: one process group per process (Gloo on the CPU, NCCL
// with a CUDA LibTorch), rendezvous through a TCPStore configured the torchrun way (RANK, WORLD_SIZE,
// LOCAL_RANK, MASTER_ADDR, MASTER_PORT). Without those variables nothing starts and every call below is the
// identity of a world of one, so single-process code needs no branch.
//
// Every collective either completes or throws DistributedError (core/error.h) within run.distributed.timeout_s: a peer that
// died closes its sockets (an error at once), a peer that hangs runs into the timeout.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <torch/types.h>

#include "core/error.h"

namespace ude2 {

namespace dist {

// Where this process stands in the job, from the torchrun variables.
struct Env {
  int rank = 0;
  int world = 1;
  int local_rank = 0;
  std::string master_addr = "127.0.0.1";
  int master_port = 29500;
};

// The job this process belongs to, or nullopt when WORLD_SIZE is unset (a plain run). A variable that is
// set but malformed, or a RANK outside [0, WORLD_SIZE), is a UserError naming it.
std::optional<Env> env_from_environment();

// Join the job: TCPStore rendezvous (rank 0 hosts it) and the process group. `timeout` bounds the
// rendezvous and every later collective.
void init(const Env& env, std::chrono::milliseconds timeout);
// Leave it (also done at exit); safe to call when never joined.
void shutdown();

bool active();        // joined a job of world > 1
int rank();           // 0 when not active
int world();          // 1 when not active
bool is_main();       // rank 0: the one that writes logs, metrics, samples and checkpoints
std::string where();  // "rank 1 of 2" (for messages)

// Collectives (in place; identities in a world of one). Every rank must call them in the same order.
void all_reduce_sum(torch::Tensor& t);
void broadcast(torch::Tensor& t, int root = 0);
void barrier();
// The rows of every rank's `t` (first dimensions may differ, the rest must agree), in rank order.
// `counts`, when given, receives each rank's number of rows.
torch::Tensor all_gather_rows(const torch::Tensor& t, std::vector<int64_t>* counts = nullptr);
// Every rank's string, in rank order (through the store).
std::vector<std::string> all_gather_strings(const std::string& mine);

// An all-reduce (sum) in flight; wait() completes it (or throws DistributedError).
class Pending {
 public:
  Pending();
  ~Pending();
  Pending(Pending&&) noexcept;
  Pending& operator=(Pending&&) noexcept;
  void wait();
  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
  friend Pending all_reduce_sum_async(torch::Tensor t);
};
Pending all_reduce_sum_async(torch::Tensor t);

}  // namespace dist
}  // namespace ude2
