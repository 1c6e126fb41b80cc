#include "cli/common.h"

#include <torch/torch.h>

#include <fmt/format.h>

#include <cmath>
#include <csignal>
#include <iostream>
#include <thread>

#include "cli/kinds.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "train/distributed.h"

namespace ude2::cli {

namespace {
// The first line of a message, with the control bytes that an input file may have put in it (an escape
// sequence in a file name or a quoted value) written as \xNN, so an error cannot drive the terminal.
std::string first_line(const std::string& s) {
  const size_t nl = s.find('\n');
  std::string out;
  for (const char c : nl == std::string::npos ? s : s.substr(0, nl)) {
    const auto u = static_cast<unsigned char>(c);
    if (u < 0x20 || u == 0x7f) {
      static const char* hex = "0123456789abcdef";
      out += "\\x";
      out += hex[u >> 4];
      out += hex[u & 15];
    } else {
      out += c;
    }
  }
  return out;
}
}  // namespace

int run_main(CLI::App& app, int argc, char** argv, const std::function<int()>& body) {
  try {
    try {
      app.parse(argc, argv);
    } catch (const CLI::CallForHelp& e) {
      return app.exit(e);
    } catch (const CLI::CallForAllHelp& e) {
      return app.exit(e);
    } catch (const CLI::ParseError& e) {
      std::cerr << "error: " << first_line(e.what()) << " (see " << app.get_name() << " --help)\n";
      return kExitUser;
    }
    return body();
  } catch (const UserError& e) {
    std::cerr << "error: " << first_line(e.what()) << "\n";
    return kExitUser;
  } catch (const DivergedError& e) {
    std::cerr << "error: " << first_line(e.what()) << "\n";
    return kExitDiverged;
  } catch (const DistributedError& e) {
    std::cerr << "error: " << first_line(e.what()) << "\n";
    return kExitDistributed;
  } catch (const InterruptedError& e) {
    std::cerr << e.what() << "\n";
    return 128 + e.signal;
  } catch (const c10::Error& e) {
    std::cerr << "internal error: " << first_line(e.what_without_backtrace()) << "\n";
    return kExitInternal;
  } catch (const std::exception& e) {
    std::cerr << "internal error: " << first_line(e.what()) << "\n";
    return kExitInternal;
  }
}

void add_config_options(CLI::App& app, ConfigArgs& args, bool config_required) {
  auto* opt = app.add_option("--config,-c", args.config, "experiment config (JSON; may \"extends\" another)");
  if (config_required) opt->required();
  app.add_option("--set", args.sets, "override a config key: --set train.max_steps=100 (value parsed as JSON)")
      ->take_all()
      ->allow_extra_args(false);
  app.add_flag("--print-config", args.print_config, "print the resolved config (defaults included) and exit");
  app.add_option("--log-level", args.log_level, "trace, debug, info, warn, error (default: run.log_level)");
}

namespace {
Experiment finish_experiment(config::Document doc, const std::vector<std::string>& sets) {
  for (const auto& s : sets) config::apply_override(doc, s);
  Experiment e;
  e.cfg = config::parse<ExperimentConfig>(doc);
  e.plan = plan_task(e.cfg, doc);
  e.resolved = resolved_config(e.cfg, e.plan);
  e.doc = std::move(doc);
  return e;
}
}  // namespace

CLI::Validator finite_number(double min, bool exclusive, double max, bool has_max) {
  std::string rule = fmt::format("a finite number {} {:g}", exclusive ? ">" : ">=", min);
  if (has_max) rule += fmt::format(" and <= {:g}", max);
  return CLI::Validator(
      [=](std::string& text) -> std::string {
        double v = 0;
        size_t used = 0;
        try {
          v = std::stod(text, &used);
        } catch (const std::exception&) {
          used = 0;
        }
        if (used != text.size() || !std::isfinite(v) || (exclusive ? v <= min : v < min) || (has_max && v > max))
          return "expected " + rule + ", got " + text;
        return "";
      },
      rule);
}

Experiment load_experiment(const ConfigArgs& args) {
  if (args.config.empty()) throw UserError("--config: required (a JSON experiment config)");
  return finish_experiment(config::load(args.config), args.sets);
}

Experiment load_checkpoint_experiment(const std::string& checkpoint_dir, const std::vector<std::string>& sets) {
  const std::string path = fs::join(checkpoint_dir, "config.json");
  return finish_experiment(config::from_string(fs::read_file(path), path), sets);
}

void apply_runtime(const ExperimentConfig& cfg, const std::string& log_level_override) {
  // In a data parallel job (torchrun's variables, or ude2-train --nproc) only rank 0 talks at info level, and
  // run.threads = 0 shares the cores among the machine's workers (LOCAL_WORLD_SIZE) instead of giving each all.
  const auto job = dist::env_from_environment();
  std::string level = log_level_override.empty() ? cfg.run.log_level : log_level_override;
  if (job && job->rank > 0 && (level == "info" || level == "debug" || level == "trace")) level = "warn";
  log::init(level);
  int64_t requested = cfg.run.threads;
  int local_world = 1;
  if (const char* lws = std::getenv("LOCAL_WORLD_SIZE"); job && lws && std::atoi(lws) > 1) local_world = std::atoi(lws);
  if (requested == 0 && local_world > 1)
    requested = std::max<int64_t>(1, static_cast<int64_t>(std::thread::hardware_concurrency()) / local_world);
  const int threads = runtime::set_threads(requested);
  runtime::set_device(cfg.run.device);
  runtime::seed_everything(static_cast<uint64_t>(cfg.run.seed));
  log::info("runtime", "threads: {} intra-op (run.threads = {}{}), device {}, seed {}", threads, cfg.run.threads,
            local_world > 1 ? fmt::format(", {} workers on this machine", local_world) : std::string(),
            runtime::device().str(), cfg.run.seed);
}

std::pair<int, int> parse_size(const std::string& size, const std::string& option) {
  const auto x = size.find('x');
  try {
    size_t used = 0;
    if (x == std::string::npos) throw std::invalid_argument("no x");
    const int w = std::stoi(size.substr(0, x), &used);
    if (used != x) throw std::invalid_argument("width");
    const int h = std::stoi(size.substr(x + 1), &used);
    if (used != size.size() - x - 1) throw std::invalid_argument("height");
    return {w, h};
  } catch (const std::exception&) {
    throw UserError(option + " " + size + ": expected WIDTHxHEIGHT, e.g. 640x480");
  }
}

}  // namespace ude2::cli
