// ude2-data: data tools (environment report now; synth, stats, tokenize as the data issues land).
#include <iostream>

#include <ATen/Parallel.h>
#include <torch/torch.h>

#include "cli/common.h"
#include "core/runtime.h"

int main(int argc, char** argv) {
  CLI::App app{"ude2-data: build, inspect and convert data sets."};
  app.require_subcommand(1);
  auto* env = app.add_subcommand("env", "print the LibTorch build, BLAS and thread settings this binary runs with");
  int64_t threads = 0;
  env->add_option("--threads", threads, "intra-op threads to set (0: all cores)");
  return ude2::cli::run_main(app, argc, argv, [&] {
    if (*env) {
      const int n = ude2::runtime::set_threads(threads);
      std::cout << "ude2 " << UDE2_VERSION << "\nintra-op threads: " << n << "\n" << at::get_parallel_info() << "\n"
                << at::show_config() << "\n";
    }
    return 0;
  });
}
