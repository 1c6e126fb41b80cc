#include <catch2/catch.hpp>

#include <cstdio>

#include "core/progress.h"

using namespace ude2;
using Catch::Matchers::Contains;

TEST_CASE("durations format as h/m/s", "[progress]") {
  CHECK(format_duration(12.4) == "12s");
  CHECK(format_duration(187) == "3m07s");
  CHECK(format_duration(3720) == "1h02m");
  CHECK(format_duration(-1) == "?");
}

TEST_CASE("plain mode prints lines with counts, rate and ETA at each tenth", "[progress]") {
  std::FILE* f = std::tmpfile();
  REQUIRE(f);
  {
    Progress p("train", 100, "step", /*interactive=*/0);
    p.set_stream(f);
    for (int i = 0; i <= 100; ++i) p.update(i, "loss 1");
    p.finish("done");
  }
  std::rewind(f);
  std::string text;
  char buf[512];
  while (std::fgets(buf, sizeof buf, f)) text += buf;
  std::fclose(f);
  int lines = 0;
  for (char c : text) lines += c == '\n';
  CHECK(lines == 11);  // 10 deciles + the final line
  CHECK_THAT(text, Contains("train [############............] 50/100  50%"));
  CHECK_THAT(text, Contains("step/s ETA"));
  CHECK_THAT(text, Contains("| loss 1"));
  CHECK(text.find('\r') == std::string::npos);  // no carriage returns when not a terminal
}
