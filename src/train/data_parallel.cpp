#include "train/data_parallel.h"

#include <torch/csrc/autograd/functions/accumulate_grad.h>
#include <torch/torch.h>

#include <chrono>
#include <mutex>
#include <unordered_map>
#include <unordered_set>

#include "train/distributed.h"

namespace ude2 {

struct GradientSync::Impl {
  struct Slot {
    torch::Tensor param;
    size_t bucket = 0;
    int64_t offset = 0;  // in elements, within the bucket
    unsigned hook = 0;
    bool ready = false;
  };
  struct Bucket {
    torch::Tensor flat;
    std::vector<size_t> slots;
    size_t pending = 0;  // slots not yet ready this step
    dist::Pending work;
  };
  std::vector<Slot> slots;
  std::vector<Bucket> buckets;
  std::unordered_map<const void*, size_t> index;  // TensorImpl* -> slot
  std::vector<bool> global_unused;
  size_t next_launch = 0;
  int64_t bytes = 0;
  double waited = 0.0;
  std::mutex mutex;  // hooks may run on autograd's worker threads

  void mark_ready(size_t s) {
    Slot& slot = slots[s];
    if (slot.ready) return;
    slot.ready = true;
    Bucket& b = buckets[slot.bucket];
    if (--b.pending == 0) launch_ready();
  }
  // Buckets go out strictly in index order: a later bucket that completes first waits for the earlier ones.
  void launch_ready() {
    while (next_launch < buckets.size() && buckets[next_launch].pending == 0) {
      Bucket& b = buckets[next_launch++];
      b.work = dist::all_reduce_sum_async(b.flat);
    }
  }
};

GradientSync::GradientSync(std::vector<torch::Tensor> params, double bucket_mb) : impl_(std::make_unique<Impl>()) {
  auto& m = *impl_;
  const auto cap = static_cast<int64_t>(bucket_mb * 1024 * 1024);
  // Reverse order: the last layers' gradients arrive first in backward.
  std::vector<std::vector<size_t>> groups;
  int64_t in_bucket = 0;
  m.slots.resize(params.size());
  for (size_t k = params.size(); k-- > 0;) {
    const auto& p = params[k];
    const int64_t b = p.numel() * static_cast<int64_t>(p.element_size());
    const bool new_bucket = groups.empty() || in_bucket + b > cap ||
                            params[groups.back().front()].scalar_type() != p.scalar_type() ||
                            params[groups.back().front()].device() != p.device();
    if (new_bucket) {
      groups.emplace_back();
      in_bucket = 0;
    }
    groups.back().push_back(k);
    in_bucket += b;
    m.bytes += b;
  }
  for (size_t g = 0; g < groups.size(); ++g) {
    Impl::Bucket bucket;
    int64_t numel = 0;
    for (size_t k : groups[g]) {
      auto& slot = m.slots[k];
      slot.param = params[k];
      slot.bucket = g;
      slot.offset = numel;
      numel += params[k].numel();
      bucket.slots.push_back(k);
    }
    bucket.flat = torch::zeros({numel}, params[groups[g].front()].options().requires_grad(false));
    m.buckets.push_back(std::move(bucket));
  }
  for (size_t k = 0; k < m.slots.size(); ++k) {
    auto& slot = m.slots[k];
    m.index[slot.param.unsafeGetTensorImpl()] = k;
    Impl* impl = impl_.get();
    slot.hook = slot.param.register_hook([impl, k](const torch::Tensor& grad) {
      std::lock_guard<std::mutex> lock(impl->mutex);
      auto& s = impl->slots[k];
      auto& b = impl->buckets[s.bucket];
      b.flat.narrow(0, s.offset, s.param.numel()).copy_(grad.reshape({-1}));
      impl->mark_ready(k);
    });
  }
  m.global_unused.assign(m.slots.size(), false);
}

GradientSync::~GradientSync() {
  for (auto& s : impl_->slots) {
    try {
      s.param.remove_hook(s.hook);
    } catch (const std::exception&) {
      // the parameter's graph is gone with its module; nothing to remove
    }
  }
}

size_t GradientSync::buckets() const { return impl_->buckets.size(); }
int64_t GradientSync::bytes() const { return impl_->bytes; }
double GradientSync::wait_seconds() const {
  const double w = impl_->waited;
  impl_->waited = 0.0;
  return w;
}

void GradientSync::prepare(const torch::Tensor& loss) {
  auto& m = *impl_;
  // The parameters this loss reaches: the AccumulateGrad nodes of its graph.
  std::vector<float> used(m.slots.size(), 0.0f);
  if (loss.grad_fn()) {
    std::vector<torch::autograd::Node*> todo{loss.grad_fn().get()};
    std::unordered_set<torch::autograd::Node*> seen;
    while (!todo.empty()) {
      auto* node = todo.back();
      todo.pop_back();
      if (!seen.insert(node).second) continue;
      if (auto* acc = dynamic_cast<torch::autograd::AccumulateGrad*>(node)) {
        const auto it = m.index.find(acc->variable.unsafeGetTensorImpl());
        if (it != m.index.end()) used[it->second] = 1.0f;
      }
      for (const auto& edge : node->next_edges())
        if (edge.function) todo.push_back(edge.function.get());
    }
  }
  auto agreed = torch::tensor(used);
  dist::all_reduce_sum(agreed);
  const auto a = agreed.accessor<float, 1>();
  std::lock_guard<std::mutex> lock(m.mutex);
  m.next_launch = 0;
  for (auto& b : m.buckets) b.pending = b.slots.size();
  for (auto& s : m.slots) s.ready = false;
  for (size_t k = 0; k < m.slots.size(); ++k) {
    m.global_unused[k] = a[static_cast<int64_t>(k)] == 0.0f;
    if (used[k] == 0.0f) {
      // Not reached here: zeros for this rank's share, and no hook will come.
      auto& s = m.slots[k];
      m.buckets[s.bucket].flat.narrow(0, s.offset, s.param.numel()).zero_();
      m.mark_ready(k);
    }
  }
}

void GradientSync::finish() {
  auto& m = *impl_;
  {
    std::lock_guard<std::mutex> lock(m.mutex);
    // A parameter in the graph whose gradient never came (a branch that produced none) counts as zero.
    for (size_t k = 0; k < m.slots.size(); ++k)
      if (!m.slots[k].ready) {
        auto& s = m.slots[k];
        m.buckets[s.bucket].flat.narrow(0, s.offset, s.param.numel()).zero_();
        m.mark_ready(k);
      }
  }
  const auto t0 = std::chrono::steady_clock::now();
  for (auto& b : m.buckets) b.work.wait();
  m.waited += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double inv = 1.0 / dist::world();
  torch::NoGradGuard no_grad;
  for (auto& b : m.buckets) b.flat.mul_(inv);
  for (size_t k = 0; k < m.slots.size(); ++k) {
    auto& s = m.slots[k];
    if (m.global_unused[k]) {
      s.param.mutable_grad() = torch::Tensor();
      continue;
    }
    // The gradient is a view of its bucket (no copy); the next step overwrites it after grads are cleared.
    s.param.mutable_grad() = m.buckets[s.bucket].flat.narrow(0, s.offset, s.param.numel()).view(s.param.sizes());
  }
}

torch::Tensor gather_batch_rows(const torch::Tensor& local) {
  if (!dist::active()) return local;
  std::vector<int64_t> counts;
  const auto all = dist::all_gather_rows(local.detach(), &counts);
  int64_t before = 0;
  for (int r = 0; r < dist::rank(); ++r) before += counts[static_cast<size_t>(r)];
  const int64_t after = all.size(0) - before - local.size(0);
  // This rank's rows with their value unchanged and their gradient times W (2x - x is x exactly for W = 2).
  const double w = dist::world();
  const auto live = local * w - local.detach() * (w - 1.0);
  return torch::cat({all.narrow(0, 0, before), live, all.narrow(0, before + local.size(0), after)}, 0);
}

void broadcast_module_state(std::vector<torch::Tensor> tensors) {
  if (!dist::active()) return;
  torch::NoGradGuard no_grad;
  for (auto& t : tensors) {
    if (!t.defined()) continue;
    auto c = t.detach();
    dist::broadcast(c, 0);
  }
}

}  // namespace ude2
