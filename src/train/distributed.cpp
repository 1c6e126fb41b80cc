#include "train/distributed.h"

// c10d's Gloo process group: Debian's LibTorch (and PyTorch's own builds) are built with it, and Torch's CMake
// target passes USE_C10D_GLOO to its consumers; the header is gated on it (set here too, for a LibTorch whose
// config does not). Gloo's headers: libgloo-dev.
#ifndef USE_C10D_GLOO
#define USE_C10D_GLOO 1
#endif
#include <torch/csrc/distributed/c10d/PrefixStore.hpp>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#if defined(USE_C10D_NCCL)
#include <torch/csrc/distributed/c10d/ProcessGroupNCCL.hpp>
#endif
#include <torch/torch.h>

#include <cstdlib>
#include <exception>

#include "core/error.h"
#include "core/log.h"
#include "core/runtime.h"

namespace ude2::dist {

namespace {

struct Group {
  Env env;
  std::chrono::milliseconds timeout{0};
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::ProcessGroup> group;
  int64_t string_round = 0;  // all_gather_strings keys are unique per call
};

Group* g_group = nullptr;

[[noreturn]] void fail(const std::string& what, const std::string& detail) {
  // The first line of c10's message says what happened; its backtrace is noise here.
  std::string first = detail.substr(0, detail.find('\n'));
  const double secs = g_group ? g_group->timeout.count() / 1000.0 : 0.0;
  throw DistributedError(fmt::format("distributed: {} ({}) failed: {}; another rank died or did not answer within "
                                     "run.distributed.timeout_s = {:g} s",
                                     what, where(), first, secs));
}

void run(const char* what, const c10::intrusive_ptr<c10d::Work>& work) {
  try {
    work->wait();
  } catch (const c10::Error& e) {
    fail(what, e.what_without_backtrace());
  } catch (const std::exception& e) {
    fail(what, e.what());
  }
}

int parse_int(const char* name, const char* value, int lo, int hi) {
  char* end = nullptr;
  errno = 0;
  const long v = std::strtol(value, &end, 10);
  if (errno != 0 || end == value || *end != '\0' || v < lo || v > hi)
    throw UserError(fmt::format("environment variable {} = '{}': expected an integer in [{}, {}]", name, value, lo,
                                hi));
  return static_cast<int>(v);
}

bool is_loopback(const std::string& addr) { return addr == "localhost" || addr.rfind("127.", 0) == 0 || addr == "::1"; }

}  // namespace

std::optional<Env> env_from_environment() {
  const char* world = std::getenv("WORLD_SIZE");
  if (world == nullptr || *world == '\0') return std::nullopt;
  Env e;
  e.world = parse_int("WORLD_SIZE", world, 1, 65536);
  const char* rank = std::getenv("RANK");
  if (rank == nullptr)
    throw UserError("environment variable RANK: not set (WORLD_SIZE is); expected the process's rank");
  e.rank = parse_int("RANK", rank, 0, e.world - 1);
  if (const char* local = std::getenv("LOCAL_RANK")) e.local_rank = parse_int("LOCAL_RANK", local, 0, 65535);
  if (const char* addr = std::getenv("MASTER_ADDR"); addr && *addr) e.master_addr = addr;
  if (const char* port = std::getenv("MASTER_PORT")) e.master_port = parse_int("MASTER_PORT", port, 1, 65535);
  return e;
}

void init(const Env& env, std::chrono::milliseconds timeout) {
  if (g_group != nullptr) throw std::logic_error("dist::init called twice");
  if (env.world <= 1) return;
  auto g = std::make_unique<Group>();
  g->env = env;
  g->timeout = timeout;
  try {
    c10d::TCPStoreOptions o;
    o.port = static_cast<std::uint16_t>(env.master_port);
    o.isServer = env.rank == 0;
    o.numWorkers = static_cast<size_t>(env.world);
    o.waitWorkers = true;
    o.timeout = timeout;
    g->store = c10::make_intrusive<c10d::TCPStore>(env.master_addr, o);
  } catch (const std::exception& e) {
    const std::string m = e.what();
    throw DistributedError(fmt::format("distributed: rendezvous at {}:{} (rank {} of {}) failed: {}", env.master_addr,
                                       env.master_port, env.rank, env.world, m.substr(0, m.find('\n'))));
  }
  try {
#if defined(USE_C10D_NCCL)
    if (runtime::device().is_cuda()) {
      auto o = c10d::ProcessGroupNCCL::Options::create();
      o->timeout = timeout;
      g->group = c10::make_intrusive<c10d::ProcessGroupNCCL>(g->store, env.rank, env.world, o);
    }
#endif
    if (!g->group) {
      auto o = c10d::ProcessGroupGloo::Options::create(timeout);
      if (is_loopback(env.master_addr))
        o->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1"));
      else if (const char* ifname = std::getenv("GLOO_SOCKET_IFNAME"); ifname && *ifname)
        o->devices.push_back(c10d::ProcessGroupGloo::createDeviceForInterface(ifname));
      else o->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
      // One worker thread: the collectives run in issue order, and the cores stay with the compute.
      o->threads = 1;
      g->group = c10::make_intrusive<c10d::ProcessGroupGloo>(c10::make_intrusive<c10d::PrefixStore>("ude2", g->store),
                                                             env.rank, env.world, o);
    }
  } catch (const std::exception& e) {
    const std::string m = e.what();
    throw DistributedError(fmt::format("distributed: process group (rank {} of {}) failed: {}", env.rank, env.world,
                                       m.substr(0, m.find('\n'))));
  }
  g_group = g.release();
  log::info("dist", "joined: rank {} of {} (local rank {}), {} backend, rendezvous {}:{}", env.rank, env.world,
            env.local_rank, g_group->group->getBackendName(), env.master_addr, env.master_port);
}

void shutdown() {
  delete g_group;
  g_group = nullptr;
}

bool active() { return g_group != nullptr; }
int rank() { return g_group ? g_group->env.rank : 0; }
int world() { return g_group ? g_group->env.world : 1; }
bool is_main() { return rank() == 0; }
std::string where() { return fmt::format("rank {} of {}", rank(), world()); }

void all_reduce_sum(torch::Tensor& t) {
  if (!g_group) return;
  std::vector<torch::Tensor> ts{t};
  run("all-reduce", g_group->group->allreduce(ts, c10d::AllreduceOptions{}));
}

void broadcast(torch::Tensor& t, int root) {
  if (!g_group) return;
  std::vector<torch::Tensor> ts{t};
  c10d::BroadcastOptions o;
  o.rootRank = root;
  run("broadcast", g_group->group->broadcast(ts, o));
}

void barrier() {
  if (!g_group) return;
  // A tiny all-reduce: Gloo's barrier has no timeout of its own on some paths; this one has the group's.
  auto t = torch::zeros({1}, torch::TensorOptions().device(runtime::device()));
  all_reduce_sum(t);
}

torch::Tensor all_gather_rows(const torch::Tensor& t, std::vector<int64_t>* row_counts) {
  if (!g_group) {
    if (row_counts) *row_counts = {t.size(0)};
    return t;
  }
  const int w = world();
  auto rows = torch::full({w}, 0, torch::TensorOptions().dtype(torch::kLong).device(t.device()));
  rows[rank()] = t.size(0);
  all_reduce_sum(rows);
  const auto counts = rows.cpu();
  int64_t most = 0;
  for (int r = 0; r < w; ++r) most = std::max(most, counts[r].item<int64_t>());
  if (row_counts) {
    row_counts->clear();
    for (int r = 0; r < w; ++r) row_counts->push_back(counts[r].item<int64_t>());
  }
  auto shape = t.sizes().vec();
  shape[0] = most;
  auto padded = torch::zeros(shape, t.options());
  if (t.size(0) > 0) padded.narrow(0, 0, t.size(0)).copy_(t);
  std::vector<std::vector<torch::Tensor>> out(1);
  for (int r = 0; r < w; ++r) out[0].push_back(torch::empty_like(padded));
  std::vector<torch::Tensor> in{padded};
  run("all-gather", g_group->group->allgather(out, in, c10d::AllgatherOptions{}));
  std::vector<torch::Tensor> parts;
  for (int r = 0; r < w; ++r) parts.push_back(out[0][static_cast<size_t>(r)].narrow(0, 0, counts[r].item<int64_t>()));
  return torch::cat(parts, 0);
}

std::vector<std::string> all_gather_strings(const std::string& mine) {
  if (!g_group) return {mine};
  const std::string round = "strings/" + std::to_string(g_group->string_round++) + "/";
  std::vector<std::string> out;
  try {
    g_group->store->set(round + std::to_string(rank()), std::vector<uint8_t>(mine.begin(), mine.end()));
    for (int r = 0; r < world(); ++r) {
      const auto v = g_group->store->get(round + std::to_string(r));
      out.emplace_back(v.begin(), v.end());
    }
  } catch (const std::exception& e) {
    fail("exchange through the store", e.what());
  }
  return out;
}

// ----- asynchronous all-reduce

struct Pending::Impl {
  std::vector<torch::Tensor> tensors;
  c10::intrusive_ptr<c10d::Work> work;
};

Pending::Pending() = default;
Pending::~Pending() = default;
Pending::Pending(Pending&&) noexcept = default;
Pending& Pending::operator=(Pending&&) noexcept = default;

void Pending::wait() {
  if (!impl_) return;
  auto impl = std::move(impl_);
  if (impl->work) run("gradient all-reduce", impl->work);
}

Pending all_reduce_sum_async(torch::Tensor t) {
  Pending p;
  p.impl_ = std::make_unique<Pending::Impl>();
  if (!g_group) return p;
  p.impl_->tensors.push_back(std::move(t));
  try {
    p.impl_->work = g_group->group->allreduce(p.impl_->tensors, c10d::AllreduceOptions{});
  } catch (const std::exception& e) {
    fail("gradient all-reduce", e.what());
  }
  return p;
}

}  // namespace ude2::dist
