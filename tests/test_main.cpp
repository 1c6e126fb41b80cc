#define CATCH_CONFIG_RUNNER
#include <catch2/catch.hpp>

#include <torch/torch.h>

#include "core/log.h"

int main(int argc, char** argv) {
  ude2::log::init("warn");  // keep the test output to failures
  at::set_num_threads(1);
  return Catch::Session().run(argc, argv);
}
