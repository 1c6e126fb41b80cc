// YAML files through yaml-cpp into JSON (io/yaml.h): the core schema's scalars, quoting, nesting, anchors, and
// the one-line errors naming file, line and column.
#include <catch2/catch.hpp>

#include <chrono>
#include <cmath>

#include "core/error.h"
#include "helpers.h"
#include "io/yaml.h"

using namespace ude2;
using Catch::Matchers::Contains;

TEST_CASE("YAML scalars take the core schema's types; quoted ones stay strings", "[io][yaml]") {
  const Json j = io::parse_yaml(R"(
a: 1
b: -12
c: 0x1f
d: 0o17
e: 1.5
f: 1e-3
g: .inf
h: -.inf
i: true
j: False
k: null
l: ~
m:
n: "42"
o: 'true'
p: gelu
q: .ude.seqvq
r: 1.0.2
)",
                                "t.yaml");
  CHECK(j["a"] == 1);
  CHECK(j["a"].is_number_integer());
  CHECK(j["b"] == -12);
  CHECK(j["c"] == 31);
  CHECK(j["d"] == 15);
  CHECK(j["e"].get<double>() == 1.5);
  CHECK(j["e"].is_number_float());
  CHECK(j["f"].get<double>() == Approx(1e-3));
  CHECK(std::isinf(j["g"].get<double>()));
  CHECK(j["h"].get<double>() < 0);
  CHECK(j["i"] == true);
  CHECK(j["j"] == false);
  CHECK(j["k"].is_null());
  CHECK(j["l"].is_null());
  CHECK(j["m"].is_null());
  CHECK(j["n"] == "42");
  CHECK(j["o"] == "true");
  CHECK(j["p"] == "gelu");
  CHECK(j["q"] == ".ude.seqvq");
  CHECK(j["r"] == "1.0.2");
}

TEST_CASE("YAML mappings, flow and block sequences, comments and anchors nest as JSON", "[io][yaml]") {
  const Json j = io::parse_yaml(R"(# a config
model:
  body: &enc
    channels: [512, 512]   # flow
    n_down: 2
  left: *enc
  list:
    - x
    - {y: 1}
)",
                                "t.yaml");
  CHECK(j["model"]["body"]["channels"] == Json::array({512, 512}));
  CHECK(j["model"]["left"] == j["model"]["body"]);
  CHECK(j["model"]["list"][0] == "x");
  CHECK(j["model"]["list"][1]["y"] == 1);
  CHECK(io::parse_yaml("", "empty.yaml").is_null());
  // A repeated key keeps its last value, as PyYAML does (the official config_exp1.yaml repeats one).
  CHECK(io::parse_yaml("a: 1\nb: 2\na: 3\n", "dup.yaml")["a"] == 3);
}

TEST_CASE("YAML errors name the file, line and column, in one line", "[io][yaml][errors]") {
  CHECK_THAT(test::error_of([] { io::parse_yaml("a: [1, 2\nb: 3\n", "bad.yaml"); }),
             Contains("bad.yaml:") && Contains("not valid YAML"));
  CHECK_THAT(test::error_of([] { io::parse_yaml("a: 1\n  b: 2\n", "indent.yaml"); }),
             Contains("indent.yaml:2:") && Contains("not valid YAML"));
  CHECK_THAT(test::error_of([] { io::parse_yaml("? [1, 2]\n: x\n", "key.yaml"); }),
             Contains("key.yaml:") && Contains("a mapping key must be a scalar"));
  CHECK_THAT(test::error_of([] { io::parse_yaml("a: 1\n---\nb: 2\n", "two.yaml"); }),
             Contains("two.yaml: holds 2 YAML documents; expected one"));
  CHECK_THAT(test::error_of([] { io::read_yaml_file("/nonexistent/c.yaml"); }),
             Contains("/nonexistent/c.yaml: cannot open the YAML file"));
  for (const auto& message : {test::error_of([] { io::parse_yaml("a: [1, 2\n", "x.yaml"); })})
    CHECK(message.find('\n') == std::string::npos);
}

TEST_CASE("YAML that makes yaml-cpp loop is refused in one line, within seconds", "[io][yaml][errors]") {
  // yaml-cpp 0.7 never returns on a ',' outside any flow collection (a fuzzing finding); the parse is contained.
  for (const char* text : {", 1\n", "- 1\n, 2\n"}) {
    INFO(text);
    const auto t0 = std::chrono::steady_clock::now();
    CHECK_THAT(test::error_of([&] { io::parse_yaml(text, "loop.yaml"); }),
               Contains("loop.yaml: not valid YAML: yaml-cpp did not finish parsing it"));
    CHECK(std::chrono::steady_clock::now() - t0 < std::chrono::seconds(8));
  }
  // NaN and infinities survive the hand-over from the parsing process.
  const Json j = io::parse_yaml("a: .nan\nb: -.inf\n", "special.yaml");
  CHECK(std::isnan(j["a"].get<double>()));
  CHECK(std::isinf(j["b"].get<double>()));
}
