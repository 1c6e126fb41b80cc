#define CATCH_CONFIG_RUNNER
#include <catch2/catch.hpp>

#include <torch/torch.h>

#include <cstdio>

#include "core/log.h"
#include "helpers.h"

int main(int argc, char** argv) {
  ude2::log::init("warn");  // keep the test output to failures
  at::set_num_threads(1);
  Catch::Session session;
  if (const int bad = session.applyCommandLine(argc, argv)) return bad;
  // A test case that ends with no assertion fails: it claims something it never checked (a skip is a SUCCEED
  // with its reason, test::have_input).
  auto& data = session.configData();
  data.warnings = static_cast<Catch::WarnAbout::What>(data.warnings | Catch::WarnAbout::NoAssertions);
  const int failed = session.run();
  // Explicit skips (UDE2_ALLOW_SKIP=1 and a missing input), counted after Catch's own summary.
  const auto& skipped = ude2::test::skipped_inputs();
  if (!skipped.empty()) {
    std::printf("%zu skipped (UDE2_ALLOW_SKIP=1):\n", skipped.size());
    for (const auto& s : skipped) std::printf("  skipped: %s\n", s.c_str());
  }
  return failed;
}
