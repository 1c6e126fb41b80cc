#include <catch2/catch.hpp>

#include "cli/kinds.h"
#include "core/checkpoint.h"
#include "core/config.h"
#include "core/fs.h"
#include "helpers.h"
#include "train/options.h"
#include "train/task.h"

using namespace ude2;
using ude2::test::error_of;
using Catch::Matchers::Contains;

namespace {
ExperimentConfig parse_file(const std::string& path, const std::vector<std::string>& sets = {}) {
  auto doc = config::load(path);
  for (const auto& s : sets) config::apply_override(doc, s);
  return config::parse<ExperimentConfig>(doc);
}

}  // namespace

TEST_CASE("extends deep-merges a chain, the extending file wins", "[config]") {
  test::TempDir dir("config-extends");
  dir.write("base/root.json",
            R"({"run": {"name": "root", "seed": 5}, "train": {"max_steps": 10, "optimizer": {"lr": 0.1}}})");
  dir.write("base/mid.json",
            R"({"extends": "root.json", "train": {"optimizer": {"kind": "adam"}}, "needs": ["a", "b"]})");
  const auto top = dir.write("top.json", R"({"extends": "base/mid.json", "train": {"max_steps": 20}, "needs": ["c"]})");
  const auto cfg = parse_file(top);
  CHECK(cfg.run.name == "root");
  CHECK(cfg.run.seed == 5);
  CHECK(cfg.train.max_steps == 20);
  CHECK(cfg.train.optimizer.lr == Approx(0.1));
  CHECK(cfg.train.optimizer.kind == "adam");
  CHECK(cfg.needs == std::vector<std::string>{"c"});  // arrays are replaced, not merged
  CHECK(cfg.train.keep_last == 3);                    // untouched defaults stay
}

TEST_CASE("extends: a missing target and a cycle are user errors naming the files", "[config]") {
  test::TempDir dir("config-extends-errors");
  const auto missing = dir.write("a.json", R"({"extends": "nope.json"})");
  const auto msg = error_of([&] { config::load(missing); });
  CHECK_THAT(msg, Contains(missing) && Contains("extends") && Contains("nope.json") && Contains("does not exist"));

  const auto x = dir.write("x.json", R"({"extends": "y.json", "run": {"seed": 1}})");
  dir.write("y.json", R"({"extends": "z.json"})");
  dir.write("z.json", R"({"extends": "x.json"})");
  const auto cyc = error_of([&] { config::load(x); });
  CHECK_THAT(cyc, Contains("extends cycle") && Contains("x.json") && Contains("y.json") && Contains("z.json"));

  const auto self = dir.write("self.json", R"({"extends": "self.json"})");
  CHECK_THAT(error_of([&] { config::load(self); }), Contains("extends cycle"));

  const auto bad_type = dir.write("bt.json", R"({"extends": 3})");
  CHECK_THAT(error_of([&] { config::load(bad_type); }), Contains("bt.json: extends = 3: expected a file path"));
}

TEST_CASE("unknown keys name the file, the full key path, the allowed keys and a close match", "[config]") {
  test::TempDir dir("config-unknown");
  const auto p = dir.write("c.json", R"({"train": {"optimizer": {"lr": 0.1, "wieght_decay": 0.1}}})");
  const auto msg = error_of([&] { parse_file(p); });
  CHECK_THAT(msg, Contains(p + ": train.optimizer.wieght_decay: unknown key"));
  CHECK_THAT(msg, Contains("allowed keys in train.optimizer: beta1, beta2, eps, kind, lr, weight_decay"));
  CHECK_THAT(msg, Contains("did you mean \"weight_decay\"?"));

  const auto top = dir.write("t.json", R"({"trian": {}})");
  CHECK_THAT(error_of([&] { parse_file(top); }), Contains("trian: unknown key") && Contains("did you mean \"train\"?"));

  const auto far = dir.write("f.json", R"({"run": {"zzzzzzzz": 1}})");
  const auto far_msg = error_of([&] { parse_file(far); });
  CHECK_THAT(far_msg, Contains("run.zzzzzzzz: unknown key"));
  CHECK_THAT(far_msg, !Contains("did you mean"));
}

TEST_CASE("wrong types and out-of-range values name key, value and rule", "[config]") {
  test::TempDir dir("config-types");
  const auto t = dir.write("t.json", R"({"train": {"max_steps": "ten"}})");
  CHECK(error_of([&] { parse_file(t); }) == t + ": train.max_steps = \"ten\": expected an integer, got a string");

  const auto r = dir.write("r.json", R"({"train": {"optimizer": {"lr": -0.5}}})");
  CHECK(error_of([&] { parse_file(r); }) == r + ": train.optimizer.lr = -0.5: must be > 0");

  const auto f = dir.write("f.json", R"({"train": {"keep_last": 1.5}})");
  CHECK_THAT(error_of([&] { parse_file(f); }), Contains("train.keep_last = 1.5: expected an integer"));

  const auto c = dir.write("c.json", R"({"train": {"schedule": {"kind": "cosnie"}}})");
  CHECK(
      error_of([&] { parse_file(c); }) ==
      c + ": train.schedule.kind = \"cosnie\": must be one of \"constant\", \"cosine\", \"step\" (did you mean \"cosine\"?)");

  const auto o = dir.write("o.json", R"({"train": 3})");
  CHECK_THAT(error_of([&] { parse_file(o); }), Contains("train = 3: expected an object, got an integer"));

  const auto a = dir.write("a.json", R"({"needs": ["x", 2]})");
  CHECK_THAT(error_of([&] { parse_file(a); }), Contains("needs[1] = 2: expected a string"));

  const auto j = dir.write("j.json", "{\"run\": {\"seed\": 1,}}");
  CHECK_THAT(error_of([&] { parse_file(j); }), Contains(j + ": invalid JSON") && Contains("line 1"));
}

TEST_CASE("an error in an inherited key names the file that set it", "[config]") {
  test::TempDir dir("config-sources");
  const auto base = dir.write("base.json", R"({"train": {"log_every": 0}})");
  const auto top = dir.write("top.json", R"({"extends": "base.json", "train": {"max_steps": 5}})");
  CHECK(error_of([&] { parse_file(top); }) == base + ": train.log_every = 0: must be >= 1");
}

TEST_CASE("--set overrides any key, parsed as JSON and type-checked", "[config]") {
  test::TempDir dir("config-set");
  const auto p = dir.write("c.json", R"({"run": {"name": "a"}, "train": {"max_steps": 10}})");
  const auto cfg = parse_file(p, {"train.max_steps=250", "run.name=renamed", "train.optimizer.lr=3e-3",
                                  "needs=[\"x.json\"]", "train.schedule.kind=\"cosine\""});
  CHECK(cfg.train.max_steps == 250);
  CHECK(cfg.run.name == "renamed");
  CHECK(cfg.train.optimizer.lr == Approx(3e-3));
  CHECK(cfg.needs == std::vector<std::string>{"x.json"});
  CHECK(cfg.train.schedule.kind == "cosine");

  CHECK(error_of([&] { parse_file(p, {"train.max_steps=abc"}); }) ==
        "--set: train.max_steps = \"abc\": expected an integer, got a string");
  CHECK_THAT(error_of([&] { parse_file(p, {"train.max_stesp=5"}); }),
             Contains("--set: train.max_stesp: unknown key") && Contains("did you mean \"max_steps\"?"));
  CHECK_THAT(error_of([&] { parse_file(p, {"train.max_steps"}); }), Contains("expected KEY=VALUE"));
  CHECK_THAT(error_of([&] { parse_file(p, {"train..lr=1"}); }), Contains("has an empty part"));
  CHECK_THAT(error_of([&] { parse_file(p, {"run.name.x=1"}); }), Contains("run.name is a string, not an object"));
}

TEST_CASE("the resolved config round-trips and includes defaults", "[config]") {
  test::TempDir dir("config-roundtrip");
  const auto p =
      dir.write("c.json", R"({"train": {"max_steps": 7}, "model": {"kind": "mlp_regression", "hidden": 16}})");
  auto doc = config::load(p);
  const auto cfg = config::parse<ExperimentConfig>(doc);
  const auto plan = plan_task(cfg, doc);
  const Json resolved = resolved_config(cfg, plan);
  CHECK(resolved["train"]["max_steps"] == 7);
  CHECK(resolved["train"]["optimizer"]["kind"] == "adamw");  // a default, written out
  CHECK(resolved["model"]["hidden"] == 16);
  CHECK(resolved["model"]["dropout"] == Approx(0.1));
  CHECK(resolved["data"]["batch_size"] == 32);
  // Parsing the resolved config again gives the same resolved config.
  auto again = config::from_string(resolved.dump(), "resolved");
  const auto cfg2 = config::parse<ExperimentConfig>(again);
  CHECK(resolved_config(cfg2, plan_task(cfg2, again)) == resolved);
}

TEST_CASE("model sections are checked by their kind", "[config]") {
  test::TempDir dir("config-kind");
  const auto unknown = dir.write("u.json", R"({"model": {"kind": "mlp_regresion"}})");
  auto doc = config::load(unknown);
  auto cfg = config::parse<ExperimentConfig>(doc);
  CHECK_THAT(error_of([&] { plan_task(cfg, doc); }), Contains("model.kind = \"mlp_regresion\": unknown model kind") &&
                                                         Contains("did you mean \"mlp_regression\"?"));

  const auto bad = dir.write("b.json", R"({"model": {"kind": "mlp_regression", "hiden": 3}})");
  auto doc2 = config::load(bad);
  auto cfg2 = config::parse<ExperimentConfig>(doc2);
  CHECK_THAT(error_of([&] { plan_task(cfg2, doc2); }),
             Contains(bad + ": model.hiden: unknown key") && Contains("did you mean \"hidden\"?"));
}

TEST_CASE("closest_match suggests only close words", "[config]") {
  CHECK(config::closest_match("optimzer", {"optimizer", "schedule"}) == "optimizer");
  CHECK(config::closest_match("xyz", {"optimizer", "schedule"}).empty());
  CHECK(config::closest_match("lr", {"lr", "eps"}) == "lr");
}

namespace {
struct Renamed {
  int64_t ff_dim = 7;
};
template <class V>
void describe(V& v, Renamed& o) {
  v.renamed("ff", "ff_dim");
  v.field("ff_dim", o.ff_dim, config::at_least(1));
}
}  // namespace

TEST_CASE("a renamed key: the old name still reads, both names at once is an error", "[config]") {
  test::TempDir dir("config-renamed");
  auto parse_text = [&](const std::string& text) {
    return config::parse<Renamed>(config::load(dir.write("r.json", text)));
  };
  CHECK(parse_text(R"({"ff": 64})").ff_dim == 64);
  CHECK(parse_text(R"({"ff_dim": 32})").ff_dim == 32);
  CHECK(parse_text(R"({})").ff_dim == 7);
  CHECK_THAT(error_of([&] { parse_text(R"({"ff": 64, "ff_dim": 32})"); }),
             Contains("ff") && Contains("the old name of ff_dim, which is also set"));
  CHECK_THAT(error_of([&] { parse_text(R"({"ff": 0})"); }), Contains("ff_dim"));  // rules apply to the old name too
  CHECK(config::to_json(parse_text(R"({"ff": 64})")) == Json{{"ff_dim", 64}});    // written under the new name
}

TEST_CASE("JSON nested deeper than 128 levels is refused before parsing, in files, --set and checkpoints",
          "[config][errors]") {
  test::TempDir dir("config-deep");
  const auto nested = [](int depth, const std::string& open, const std::string& close, const std::string& inner) {
    std::string s;
    for (int i = 0; i < depth; ++i) s += open;
    s += inner;
    for (int i = 0; i < depth; ++i) s += close;
    return s;
  };
  // 100,000 levels overflowed the stack (exit 139) in nlohmann's recursive parser.
  const std::string arrays = dir.write("arrays.json", "{\"run\":\n {\"name\": " + nested(100000, "[", "]", "") + "}}");
  CHECK(error_of([&] { config::load(arrays); }) == arrays + ": line 2: JSON nested deeper than 128 levels");
  const std::string objects = dir.write("objects.json", "{\"run\": " + nested(100000, "{\"a\":", "}", "1") + "}");
  CHECK_THAT(error_of([&] { config::load(objects); }), Contains("objects.json: line 1: JSON nested deeper than 128"));
  // Brackets inside strings do not count; 128 levels parse.
  const std::string fine =
      dir.write("fine.json", "{\"run\": {\"name\": \"[[[[{{{{\\\"\"}, \"x\": " + nested(126, "[", "]", "") + "}");
  CHECK(config::load(fine).json["run"]["name"] == "[[[[{{{{\"");
  auto doc = config::from_string("{\"run\": {}}", "inline");
  CHECK_THAT(error_of([&] { config::apply_override(doc, "run.name=" + nested(200, "[", "]", "")); }),
             Contains("--set run.name: line 1: JSON nested deeper than 128 levels"));
  // A number beyond double (was an internal error, exit 1).
  const std::string huge = dir.write("huge.json", R"({"run": {"seed": 1e400}})");
  CHECK_THAT(error_of([&] { config::load(huge); }),
             Contains("huge.json: invalid JSON: number overflow parsing '1e400'"));
  // A checkpoint's state.json.
  fs::make_directories(dir.file("ckpt"));
  dir.write("ckpt/state.json", nested(5000, "[", "]", ""));
  CHECK_THAT(error_of([&] { read_checkpoint_state(dir.file("ckpt")); }),
             Contains("state.json: not a valid checkpoint state (corrupt JSON: line 1: JSON nested deeper than 128"));
}

TEST_CASE("a config that is a device or a directory is refused before reading it", "[config][errors]") {
  test::TempDir dir("config-device");
  // "extends": "/dev/zero" read until memory ran out.
  const std::string zero = dir.write("zero.json", R"({"extends": "/dev/zero"})");
  CHECK(error_of([&] { config::load(zero); }) == "/dev/zero: not a regular file; expected a JSON config file");
  CHECK(error_of([&] { config::load(dir.path()); }) ==
        dir.path() + ": not a regular file; expected a JSON config file");
}
