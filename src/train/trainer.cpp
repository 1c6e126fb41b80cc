#include "train/trainer.h"

#include <torch/torch.h>

#include <chrono>
#include <cmath>
#include <csignal>
#include <cstring>
#include <filesystem>
#include <unordered_map>

#include "core/fs.h"
#include "core/log.h"
#include "core/progress.h"
#include "core/runtime.h"
#include "train/data_parallel.h"
#include "train/distributed.h"
#include "train/schedule.h"

namespace ude2 {

namespace stdfs = std::filesystem;

namespace {

void diff_into(const Json& a, const Json& b, const std::string& path, std::vector<std::string>& out, size_t limit) {
  if (out.size() >= limit) return;
  if (a.is_object() && b.is_object()) {
    for (auto it = a.begin(); it != a.end(); ++it) {
      const std::string p = path.empty() ? it.key() : path + "." + it.key();
      if (!b.contains(it.key())) out.push_back(p + ": removed");
      else diff_into(it.value(), b[it.key()], p, out, limit);
      if (out.size() >= limit) return;
    }
    for (auto it = b.begin(); it != b.end(); ++it)
      if (!a.contains(it.key())) out.push_back((path.empty() ? it.key() : path + "." + it.key()) + ": added");
    return;
  }
  if (a != b) out.push_back(path + ": " + a.dump() + " -> " + b.dump());
}

std::string signal_name(int sig) {
  return sig == SIGINT ? "SIGINT" : sig == SIGTERM ? "SIGTERM" : "signal " + std::to_string(sig);
}

std::string format_losses(const std::map<std::string, double>& means) {
  std::string out;
  for (const auto& [name, mean] : means) out += fmt::format(" : {} {:.4g}", name, mean);
  return out;
}

// Rank r > 0 draws from its own stream (dropout, sampling); rank 0's is the single-process stream.
uint64_t rank_seed(uint64_t seed, int rank) { return seed + 1 + 0x9E3779B97F4A7C15ULL * static_cast<uint64_t>(rank); }

}  // namespace

std::vector<std::string> json_differences(const Json& a, const Json& b, size_t limit) {
  std::vector<std::string> out;
  diff_into(a, b, "", out, limit);
  return out;
}

Trainer::Trainer(ExperimentConfig cfg, Json resolved, Task& task)
    : cfg_(std::move(cfg)), resolved_(std::move(resolved)), task_(task), store_(cfg_.run.out_dir) {
  // Rank 0 writes the run directory; the other ranks read its checkpoints.
  // One process owns a run directory: a second trainer on it stops here, before it writes anything (every
  // rank of a data parallel job with the same message).
  std::string taken;
  if (dist::is_main()) {
    fs::make_directories(cfg_.run.out_dir);
    try {
      lock_ = std::make_unique<fs::ExclusiveLock>(fs::join(cfg_.run.out_dir, ".lock"),
                                                  "run directory " + quote(cfg_.run.out_dir), /*wait=*/false);
    } catch (const UserError& e) {
      taken = e.what();
    }
  }
  if (dist::active()) taken = dist::all_gather_strings(taken)[0];
  if (!taken.empty()) throw UserError(taken);
  if (dist::is_main()) {
    metrics_ = MetricsLog(fs::join(cfg_.run.out_dir, "metrics.jsonl"));
    log::add_file(fs::join(cfg_.run.out_dir, "train.log"));
  }
  task_.set_shard(Shard{dist::rank(), dist::world()});
  task_.module().to(runtime::device());
  build_optimizer();
  if (dist::active())
    sync_ = std::make_unique<GradientSync>(task_.trainable_parameters(), cfg_.run.distributed.bucket_mb);
}

Trainer::~Trainer() { log::remove_files(); }

void Trainer::build_optimizer() {
  const auto& o = cfg_.train.optimizer;
  auto params = task_.trainable_parameters();
  if (params.empty()) throw std::logic_error("model kind '" + task_.kind() + "' has no trainable parameters");
  if (o.kind == "adam") {
    optimizer_ = std::make_unique<torch::optim::Adam>(
        params, torch::optim::AdamOptions(o.lr).betas({o.beta1, o.beta2}).eps(o.eps).weight_decay(o.weight_decay));
  } else {
    optimizer_ = std::make_unique<torch::optim::AdamW>(
        params, torch::optim::AdamWOptions(o.lr).betas({o.beta1, o.beta2}).eps(o.eps).weight_decay(o.weight_decay));
  }
}

void Trainer::set_lr(double lr) {
  for (auto& group : optimizer_->param_groups()) group.options().set_lr(lr);
}

void Trainer::resume(const std::string& checkpoint) {
  state_ = read_checkpoint_state(checkpoint);
  if (!state_.kind.empty() && state_.kind != task_.kind())
    throw UserError(checkpoint + ": checkpoint of model kind '" + state_.kind + "' cannot resume a run of kind '" +
                    task_.kind() + "' (use another run.out_dir)");
  load_module(task_.module(), fs::join(checkpoint, "model.pt"));
  const std::string opt_path = fs::join(checkpoint, "optimizer.pt");
  if (!fs::exists(opt_path)) throw UserError(opt_path + ": no such file (checkpoint is incomplete)");
  try {
    torch::serialize::InputArchive archive;
    archive.load_from(opt_path);
    optimizer_->load(archive);
  } catch (const c10::Error& e) {
    throw UserError(opt_path + ": cannot load optimizer state: " + e.what_without_backtrace());
  }
  task_.load_files(checkpoint);
  task_.load_state(state_.task);
  // Each rank's stream where the checkpoint has it; a rank the writing job did not have starts a fresh one
  // (resuming at another world size changes the dropout draws, not the data order).
  const int r = dist::rank();
  const auto restore = [&](const std::string& b64, const std::string& key) {
    try {
      runtime::set_rng_state(runtime::base64_decode(b64));
    } catch (const UserError& e) {
      throw UserError(fs::join(checkpoint, "state.json") + ": " + key + ": " + e.what());
    } catch (const c10::Error& e) {
      throw UserError(fs::join(checkpoint, "state.json") + ": " + key + ": not a generator state of this LibTorch (" +
                      std::to_string(runtime::base64_decode(b64).size()) + " bytes; " +
                      std::to_string(runtime::rng_state().size()) + " expected)");
    }
  };
  if (r == 0) restore(state_.rng, "rng");
  else if (r < state_.world_size && static_cast<size_t>(r - 1) < state_.rank_rngs.size())
    restore(state_.rank_rngs[static_cast<size_t>(r - 1)], "rank_rngs[" + std::to_string(r - 1) + "]");
  else
    runtime::seed_everything(rank_seed(static_cast<uint64_t>(cfg_.run.seed), r) + static_cast<uint64_t>(state_.step));
  if (state_.world_size != dist::world())
    log::info("train",
              "checkpoint written by {} process(es), resumed by {}: the data order is the same; ranks "
              "without a saved stream start fresh ones",
              state_.world_size, dist::world());
  const Json saved = read_checkpoint_config(checkpoint);
  for (const auto& d : json_differences(saved, resolved_)) log::warn("train", "config differs from checkpoint: {}", d);
  metrics_.truncate_after(state_.step);
  last_saved_step_ = state_.step;
  log::info("train", "resumed from {} (step {}, epoch {})", checkpoint, state_.step, state_.epoch);
}

std::string Trainer::save(const std::string& reason) {
  state_.kind = task_.kind();
  state_.stage = cfg_.train.stage;
  // Every rank's stream goes into the checkpoint (a collective: every rank saves at the same steps).
  const auto rngs = dist::all_gather_strings(runtime::base64_encode(runtime::rng_state()));
  state_.rng = rngs[0];
  state_.world_size = dist::world();
  state_.rank_rngs.assign(rngs.begin() + 1, rngs.end());
  state_.reason = reason;
  state_.task = task_.state();
  if (!dist::is_main()) {
    last_saved_step_ = state_.step;
    return fs::join(fs::join(cfg_.run.out_dir, "checkpoints"), CheckpointStore::name_for(state_.step));
  }
  const std::string path = store_.save(state_, resolved_, [&](const std::string& dir) {
    save_module(task_.module(), fs::join(dir, "model.pt"));
    torch::serialize::OutputArchive archive;
    optimizer_->save(archive);
    save_archive(archive, fs::join(dir, "optimizer.pt"));
    task_.save_files(dir);
  });
  store_.prune(cfg_.train.keep_last, state_.best_step);
  last_saved_step_ = state_.step;
  log::info("ckpt", "saved {} ({})", path, reason);
  return path;
}

Metrics Trainer::validate() {
  // Validation draws from its own seeded stream and gives the training stream back untouched, so
  // results do not depend on how often one validates.
  const std::string saved_rng = runtime::rng_state();
  runtime::seed_everything(static_cast<uint64_t>(cfg_.run.seed) * 7919u + 17u);
  Metrics m;
  int64_t items = 1;
  {
    torch::NoGradGuard no_grad;
    task_.module().eval();
    m = task_.validate();
    items = task_.validation_items();
    task_.module().train();
  }
  runtime::set_rng_state(saved_rng);
  if (dist::active()) {
    // The item-weighted mean of each metric over the ranks' shards (in key order, the same on every rank).
    std::vector<double> v;
    for (const auto& kv : m) v.push_back(items > 0 ? kv.second * static_cast<double>(items) : 0.0);
    v.push_back(static_cast<double>(items));
    auto t = torch::tensor(v, torch::kDouble);
    dist::all_reduce_sum(t);
    const auto a = t.accessor<double, 1>();
    size_t i = 0;
    for (auto& kv : m) kv.second = a[static_cast<int64_t>(i++)] / std::max(1.0, a[static_cast<int64_t>(v.size() - 1)]);
  }
  // A run resumed from a checkpoint of a validated step (its last step, when the command is run again after it
  // ended or was killed before it exited) validates that step again for its result but does not log it twice.
  const bool logged = state_.validated_step == state_.step;
  state_.validated_step = state_.step;
  std::string line;
  for (const auto& [name, value] : m) {
    line += fmt::format(" : {} {:.5g}", name, value);
    if (!logged) metrics_.write(state_.step, state_.epoch, cfg_.train.stage, "val/" + name, value);
  }
  const auto& best = cfg_.train.best_metric;
  bool new_best = false;
  if (!best.empty()) {
    auto it = m.find(best);
    if (it == m.end()) {
      std::string names;
      for (const auto& kv : m) names += (names.empty() ? "" : ", ") + kv.first;
      throw UserError("train.best_metric = '" + best + "': validation of model kind '" + task_.kind() +
                      "' reports: " + names);
    }
    const bool better = state_.best_step < 0 || (cfg_.train.best_mode == "min" ? it->second < state_.best_value
                                                                               : it->second > state_.best_value);
    if (better && std::isfinite(it->second)) {
      state_.best_metric = best;
      state_.best_value = it->second;
      state_.best_step = state_.step;
      new_best = true;
    }
  }
  log::info("valid", "Ep. {} : Up. {}{}{}", state_.epoch, state_.step, line, new_best ? " : new best" : "");
  TrainEvent ev{state_.step, state_.epoch, 0.0, &m};
  for (auto& f : on_validation) f(ev);
  if (new_best) save("best " + best);
  return m;
}

// ----- the phases of run()

std::optional<std::string> Trainer::checkpoint_to_resume(std::vector<std::string>& corrupt) {
  const auto all = store_.list();
  std::vector<std::string> skipped;
  for (auto it = all.rbegin(); it != all.rend(); ++it) {
    try {
      verify_checkpoint(*it);
    } catch (const UserError& e) {
      if (!fallback) throw UserError(std::string(e.what()) + " (--no-fallback: the older checkpoints are not tried)");
      log::warn("ckpt", "skipping a corrupt checkpoint: {}", e.what());
      skipped.push_back(stdfs::path(*it).filename().string());
      corrupt.push_back(*it);
      continue;
    }
    if (!skipped.empty()) {
      std::string names;
      for (const auto& n : skipped) names += (names.empty() ? "" : ", ") + n;
      log::warn("ckpt", "resuming from {}, the newest valid checkpoint; skipped (corrupt): {}", *it, names);
    }
    return *it;
  }
  if (!skipped.empty())
    throw UserError(fmt::format("run.out_dir = {}: every checkpoint is corrupt ({} of them, newest {}); move "
                                "{}/checkpoints away to train afresh",
                                quote(cfg_.run.out_dir), skipped.size(), skipped.front(), cfg_.run.out_dir));
  return std::nullopt;
}

int64_t Trainer::start(TrainResult& result) {
  if (dist::is_main()) {
    // This process holds the run directory's lock: what a crash left in it is its own.
    for (const auto& what : store_.clean_temporaries()) log::warn("ckpt", "left by an interrupted run: {}", what);
    fs::write_file_atomic(fs::join(cfg_.run.out_dir, "config.json"), resolved_.dump(2) + "\n");
  }
  std::vector<std::string> corrupt;
  const auto latest = checkpoint_to_resume(corrupt);
  if (dist::active()) {
    // Every rank must resume from the same checkpoint: the run directory is on a filesystem they share.
    const auto seen = dist::all_gather_strings(latest.value_or("none"));
    for (size_t r = 1; r < seen.size(); ++r)
      if (seen[r] != seen[0])
        throw UserError(fmt::format("run.out_dir = {}: rank 0 sees checkpoint {} and rank {} sees {}; every rank "
                                    "must see the same run directory (a shared filesystem)",
                                    quote(cfg_.run.out_dir), seen[0], r, seen[r]));
  }
  // A corrupt checkpoint left in the store would count as kept when pruning (deleting good ones) and be named as
  // the latest: out of the store with it, once every rank has made its choice.
  if (dist::is_main())
    for (const auto& c : corrupt) store_.move_aside(c);
  if (latest) {
    resume(*latest);
    result.resumed_from = state_.step;
  } else {
    state_ = CheckpointState{};
    if (fs::exists(metrics_.path())) metrics_.truncate_after(-1);
    // The training stream (dropout, sampling) is a function of the seed (and rank) alone, whatever ran before.
    runtime::seed_everything(rank_seed(static_cast<uint64_t>(cfg_.run.seed), dist::rank()));
  }
  if (dist::active()) {
    // One start for all: rank 0's parameters and buffers (equal already when every rank built alike).
    std::vector<torch::Tensor> state = task_.module().parameters();
    for (const auto& b : task_.module().buffers()) state.push_back(b);
    broadcast_module_state(state);
  }
  const int64_t per_epoch = task_.steps_per_epoch();
  if (per_epoch <= 0) throw UserError("model kind '" + task_.kind() + "': the training split yields no batches");
  int64_t parameters = 0;
  for (const auto& p : task_.trainable_parameters()) parameters += p.numel();
  const int64_t horizon = schedule_horizon(cfg_.train, per_epoch);
  log::info("train", "{}: model kind {}, {} parameters, {} steps/epoch, steps {} -> {}{}", cfg_.run.name, task_.kind(),
            parameters, per_epoch, state_.step, horizon,
            horizon < cfg_.train.max_steps
                ? fmt::format(" (train.max_epochs {}; the schedule's horizon)", cfg_.train.max_epochs)
                : std::string());
  if (sync_)
    log::info("dist",
              "data parallel over {} processes: every global batch split in {}, gradients averaged in {} "
              "bucket(s) of up to {:g} MB ({:.1f} MB per step)",
              dist::world(), dist::world(), sync_->buckets(), cfg_.run.distributed.bucket_mb,
              sync_->bytes() / 1048576.0);
  return per_epoch;
}

Trainer::Step Trainer::step(double lr) {
  set_lr(lr);
  // Gradients are cleared to undefined, not to zero: Adam skips a parameter whose gradient is undefined, so a
  // module that took no part in a step (another domain's head) is left bit-identical, momentum and decay included.
  task_.module().zero_grad(/*set_to_none=*/true);
  for (auto& p : task_.trainable_parameters()) p.mutable_grad() = torch::Tensor();
  Step out;
  out.losses = task_.step(state_.step_in_epoch);
  if (sync_) sync_->prepare(out.losses.total);
  out.losses.total.backward();
  if (sync_) sync_->finish();
  // One host transfer per step: the loss (summed over ranks), a stop asked on any rank, the gradient norm.
  auto shared = torch::stack({out.losses.total.detach().to(torch::kDouble).reshape({}),
                              torch::full({}, static_cast<double>(runtime::stop_requested()),
                                          torch::TensorOptions().dtype(torch::kDouble).device(runtime::device()))});
  dist::all_reduce_sum(shared);
  const auto host = torch::cat({shared, gradient_norm().reshape({1})}).cpu();
  const auto h = host.accessor<double, 1>();
  out.loss = h[0] / dist::world();
  out.stop_signal = h[1] > 0 ? (runtime::stop_requested() ? runtime::stop_requested() : SIGTERM) : 0;
  out.grad_norm = h[2];
  if (!std::isfinite(out.loss)) {
    const auto latest = store_.latest();
    throw DivergedError(fmt::format("non-finite loss ({}) at step {} (epoch {}); the step was not applied; last "
                                    "good checkpoint: {}; try a lower train.optimizer.lr or set train.grad_clip",
                                    out.loss, state_.step + 1, state_.epoch, latest ? *latest : std::string("none")));
  }
  if (!std::isfinite(out.grad_norm)) throw_diverged_gradients();
  const double clip = cfg_.train.grad_clip;
  if (clip > 0 && out.grad_norm > clip) {
    const double scale = clip / (out.grad_norm + 1e-6);
    for (auto& p : task_.trainable_parameters())
      if (p.grad().defined()) p.mutable_grad().mul_(scale);
  }
  optimizer_->step();
  ++state_.step;
  ++state_.step_in_epoch;
  return out;
}

torch::Tensor Trainer::gradient_norm() {
  // The global gradient norm, from per-parameter norms summed in double (a float sum of squares overflows long
  // before the gradients do), on the device: no host copy per parameter.
  std::vector<torch::Tensor> norms;
  for (auto& p : task_.trainable_parameters())
    if (p.grad().defined()) norms.push_back(p.grad().norm().to(torch::kDouble));
  if (norms.empty()) return torch::zeros({}, torch::TensorOptions().dtype(torch::kDouble).device(runtime::device()));
  return torch::stack(norms).pow(2).sum().sqrt();
}

void Trainer::throw_diverged_gradients() {
  // Name the parameters with the largest (or non-finite) gradients: that is where to look.
  std::unordered_map<const void*, std::string> names;
  for (const auto& item : task_.module().named_parameters()) names[item.value().unsafeGetTensorImpl()] = item.key();
  std::vector<std::pair<double, torch::Tensor>> norms;
  for (auto& p : task_.trainable_parameters())
    if (p.grad().defined()) norms.emplace_back(p.grad().norm().item<double>(), p);
  std::stable_sort(norms.begin(), norms.end(), [](const auto& a, const auto& b) {
    return !std::isfinite(a.first) ? std::isfinite(b.first) : std::isfinite(b.first) && a.first > b.first;
  });
  std::string worst;
  for (size_t i = 0; i < std::min<size_t>(3, norms.size()); ++i) {
    const auto it = names.find(norms[i].second.unsafeGetTensorImpl());
    worst += fmt::format("{}{} {:.3g}", i ? ", " : "", it == names.end() ? "?" : it->second, norms[i].first);
  }
  const auto latest = store_.latest();
  throw DivergedError(fmt::format("non-finite gradient norm at step {} (epoch {}; largest: {}); the step was not "
                                  "applied; last good checkpoint: {}; try a lower train.optimizer.lr or set "
                                  "train.grad_clip",
                                  state_.step + 1, state_.epoch, worst, latest ? *latest : std::string("none")));
}

void Trainer::Interval::add(const Step& s) {
  loss_sum += s.loss;
  examples += s.losses.examples;
  for (const auto& [name, value] : s.losses.parts) {
    auto& sum = part_sums[name];
    const auto v = value.detach().to(torch::kDouble).reshape({});
    sum = sum.defined() ? sum + v : v;
  }
  ++count;
}

void Trainer::log_interval(Interval& interval, double lr, double grad_norm, TrainResult& result) {
  const auto& t = cfg_.train;
  const auto now = std::chrono::steady_clock::now();
  const double secs = std::chrono::duration<double>(now - interval.started).count();
  interval.started = now;
  const double mean_loss = interval.loss_sum / interval.count;
  if (interval.first) result.first_loss = mean_loss;
  interval.first = false;
  result.last_loss = mean_loss;
  // The parts come to the host once per interval, averaged over the ranks (every rank logs at the same steps).
  std::map<std::string, double> means{{"loss", mean_loss}};
  if (!interval.part_sums.empty()) {
    std::vector<torch::Tensor> sums;
    for (const auto& kv : interval.part_sums) sums.push_back(kv.second);
    auto all = torch::stack(sums);
    dist::all_reduce_sum(all);
    const auto host = all.cpu();
    size_t i = 0;
    for (const auto& kv : interval.part_sums)
      means[kv.first] = host[static_cast<int64_t>(i++)].item<double>() / interval.count / dist::world();
  }
  // Examples per step, summed over the ranks (every rank reports alike, so every rank takes part or none).
  if (interval.examples > 0) {
    auto examples = torch::tensor({static_cast<double>(interval.examples)}, torch::kDouble);
    dist::all_reduce_sum(examples);
    metrics_.write(state_.step, state_.epoch, t.stage, "train/examples", examples.item<double>() / interval.count);
  }
  for (const auto& [name, mean] : means) metrics_.write(state_.step, state_.epoch, t.stage, "train/" + name, mean);
  metrics_.write(state_.step, state_.epoch, t.stage, "train/lr", lr);
  metrics_.write(state_.step, state_.epoch, t.stage, "train/grad_norm", grad_norm);
  std::string sync;
  if (sync_) {
    const double ms = 1000.0 * sync_->wait_seconds() / interval.count;
    metrics_.write(state_.step, state_.epoch, t.stage, "train/allreduce_wait_ms", ms);
    sync = fmt::format(" : all-reduce wait {:.1f} ms/step", ms);
  }
  log::info("train", "Ep. {} : Up. {}{} : lr {:.3g} : {:.1f} steps/s{}", state_.epoch, state_.step,
            format_losses(means), lr, interval.count / std::max(1e-9, secs), sync);
  interval.loss_sum = 0.0;
  interval.part_sums.clear();
  interval.examples = 0;
  interval.count = 0;
}

void Trainer::stop_if_asked(Progress& progress, int sig) {
  // `sig` was agreed by every rank in the step, so all of them stop at the same step.
  if (!sig) return;
  progress.finish();
  const std::string path = last_saved_step_ == state_.step ? store_.latest().value_or("") : save(signal_name(sig));
  runtime::clear_stop();
  throw InterruptedError(fmt::format("interrupted by {} at step {}; checkpoint {}; run the same command again "
                                     "to resume",
                                     signal_name(sig), state_.step, path),
                         sig);
}

void Trainer::finish(const Interval& interval, bool validated_now, TrainResult& result) {
  if (interval.count > 0) {
    const double mean_loss = interval.loss_sum / interval.count;
    if (interval.first) result.first_loss = mean_loss;
    result.last_loss = mean_loss;
  }
  if (!validated_now) result.last_validation = validate();
  // Decided on what every rank knows alike (not on the filesystem, which rank 0 may be writing to just now).
  if (last_saved_step_ != state_.step) result.last_checkpoint = save("final");
  else result.last_checkpoint = dist::is_main() ? store_.latest().value_or("") : std::string();
  result.steps = state_.step;
  // No rank leaves before rank 0's final checkpoint is in place (a later stage reads it at once).
  dist::barrier();
  log::info("train", "done: {} steps, checkpoint {}", state_.step, result.last_checkpoint);
}

// ----- the loop

TrainResult Trainer::run() {
  const auto& t = cfg_.train;
  TrainResult result;
  const int64_t per_epoch = start(result);
  const uint64_t seed = static_cast<uint64_t>(cfg_.run.seed);
  runtime::install_stop_handlers();
  struct Restore {
    ~Restore() { runtime::uninstall_stop_handlers(); }
  } restore;

  task_.module().train();
  task_.start_epoch(state_.epoch, seed);
  // The bar is for people watching: shown at log level info and below.
  // The schedule anneals over the steps this run will take (max_epochs can end it before max_steps).
  const int64_t horizon = schedule_horizon(t, per_epoch);
  Progress progress("train", horizon, "step", log::get().should_log(spdlog::level::info) ? -1 : 2);
  Interval interval;
  interval.started = std::chrono::steady_clock::now();
  bool validated_now = false;
  auto epochs_done = [&] { return t.max_epochs > 0 && state_.epoch >= t.max_epochs; };
  while (state_.step < t.max_steps && !epochs_done()) {
    if (state_.step_in_epoch >= per_epoch) {
      TrainEvent ev{state_.step, state_.epoch, 0.0, nullptr};
      for (auto& f : on_epoch) f(ev);
      ++state_.epoch;
      state_.step_in_epoch = 0;
      if (epochs_done()) break;
      task_.start_epoch(state_.epoch, seed);
    }
    const double lr = t.optimizer.lr * lr_factor(t.schedule, state_.step, horizon);
    const Step s = step(lr);
    ++result.steps_this_run;
    validated_now = false;
    interval.add(s);
    for (const auto& [name, value] : task_.after_step(state_.step)) {
      metrics_.write(state_.step, state_.epoch, t.stage, "train/" + name, value);
      log::debug("train", "step {} : {} {}", state_.step, name, value);
    }
    progress.update(state_.step, fmt::format("loss {:.4g}", s.loss));
    TrainEvent ev{state_.step, state_.epoch, s.loss, nullptr};
    for (auto& f : on_step) f(ev);

    if (state_.step % t.log_every == 0 || state_.step == horizon) log_interval(interval, lr, s.grad_norm, result);
    log::throw_if_file_failed();  // train.log could not be written (a full disk): stop, as metrics.jsonl would
    if (t.validate_every > 0 && state_.step % t.validate_every == 0) {
      result.last_validation = validate();
      validated_now = true;
    }
    if (t.checkpoint_every > 0 && state_.step % t.checkpoint_every == 0 && last_saved_step_ != state_.step)
      result.last_checkpoint = save("periodic");
    // Alone, a stop asked at any moment up to here; in a job, the stop every rank agreed on in the step.
    stop_if_asked(progress, dist::active() ? s.stop_signal : runtime::stop_requested());
  }
  progress.finish(fmt::format("loss {:.4g}", result.last_loss));
  finish(interval, validated_now, result);
  return result;
}

}  // namespace ude2
