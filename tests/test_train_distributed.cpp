// Data parallel training on c10d (Gloo over loopback), through ude2-train as users run it: --nproc, and the
// torchrun variables set by hand.
#include <catch2/catch.hpp>

#include <torch/torch.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>

#include "cli/launch.h"
#include "core/checkpoint.h"
#include "core/fs.h"
#include "helpers.h"

using namespace ude2;
using Catch::Matchers::Contains;

namespace {

test::CommandResult train(const std::string& args) {
  return test::run_command(test::program("ude2-train") + " " + args);
}

// Every tensor of a saved module (parameters and buffers), by dotted name.
void read_all(torch::serialize::InputArchive& a, const std::string& prefix, std::map<std::string, torch::Tensor>& out) {
  for (const auto& key : a.keys()) {
    torch::Tensor t;
    if (a.try_read(key, t) || a.try_read(key, t, /*is_buffer=*/true)) {
      out[prefix + key] = t;
      continue;
    }
    torch::serialize::InputArchive sub;
    if (a.try_read(key, sub)) read_all(sub, prefix + key + ".", out);
  }
}

std::map<std::string, torch::Tensor> tensors_of(const std::string& model_pt) {
  torch::serialize::InputArchive a;
  a.load_from(model_pt);
  std::map<std::string, torch::Tensor> out;
  read_all(a, "", out);
  return out;
}

// The largest absolute difference between the floating tensors of two saved modules (and the count compared).
std::pair<double, size_t> max_difference(const std::string& a, const std::string& b) {
  const auto ta = tensors_of(a), tb = tensors_of(b);
  REQUIRE(ta.size() == tb.size());
  double worst = 0.0;
  size_t n = 0;
  for (const auto& [name, t] : ta) {
    INFO(name);
    REQUIRE(tb.count(name));
    REQUIRE(t.sizes() == tb.at(name).sizes());
    if (!t.is_floating_point()) {
      CHECK(torch::equal(t, tb.at(name)));
      continue;
    }
    worst = std::max(worst, (t.to(torch::kDouble) - tb.at(name).to(torch::kDouble)).abs().max().item<double>());
    ++n;
  }
  return {worst, n};
}

std::string final_model(const std::string& run_dir) {
  CheckpointStore store(run_dir);
  const auto latest = store.latest();
  REQUIRE(latest);
  return fs::join(*latest, "model.pt");
}

// mlp_regression without dropout (each rank draws its own dropout masks, so with dropout the ranks' samples
// differ from one process's), a constant learning rate (so a run can be continued to a later max_steps).
std::string regression(const std::string& out_dir, int64_t steps, const std::string& extra = "") {
  return "--config configs/examples/regression.json --set run.threads=1 --set model.dropout=0 "
         "--set train.schedule.kind=constant --set train.schedule.warmup_steps=0 --set train.log_every=50 "
         "--set train.validate_every=0 --set train.checkpoint_every=0 --set train.max_steps=" +
         std::to_string(steps) + " --set run.out_dir=" + out_dir + " " + extra;
}

}  // namespace

TEST_CASE("2 ranks x B/2 train the parameters of 1 rank x B", "[distributed]") {
  test::TempDir dir("dist-equal");
  const auto one = train(regression(dir.file("one"), 200));
  INFO(one.output);
  REQUIRE(one.status == 0);
  const auto two = train("--nproc 2 " + regression(dir.file("two"), 200));
  INFO(two.output);
  REQUIRE(two.status == 0);
  // Rank 0 alone reports and writes; the all-reduce is logged.
  CHECK(std::count(two.output.begin(), two.output.end(), '\n') > 3);
  CHECK_THAT(two.output, Contains("data parallel over 2 processes") && Contains("all-reduce wait"));
  CHECK(two.output.find("trained 200 steps") == two.output.rfind("trained 200 steps"));
  const auto [diff, n] = max_difference(final_model(dir.file("one")), final_model(dir.file("two")));
  INFO("max |difference| " << diff << " over " << n << " tensors");
  CHECK(n == 6);
  // Float sums in another order (two half batches, then the all-reduce) and 200 Adam steps: measured 1.6e-7.
  CHECK(diff < 1e-5);
  // The same validation figures: each rank validates its half, the means are weighted by rows.
  const auto val = [](const std::string& out) { return out.substr(out.find("val_mse=")).substr(0, 15); };
  CHECK(val(one.output) == val(two.output));
}

TEST_CASE("run.nproc starts the workers from the config, for the run and for each need", "[distributed]") {
  test::TempDir dir("dist-config");
  const std::string base = std::filesystem::absolute("configs/examples/regression.json").string();
  const auto write = [&](const std::string& name, const std::string& body) {
    fs::write_file_atomic(dir.file(name), "{\"extends\": \"" + base + "\", " + body + "}");
    return dir.file(name);
  };
  const std::string plain = "\"model\": {\"dropout\": 0}, \"train\": {\"max_steps\": 60, \"validate_every\": 0, "
                            "\"checkpoint_every\": 0, \"schedule\": {\"kind\": \"constant\", \"warmup_steps\": 0}}";
  // The run section: its directory under dir, and two workers of one thread each when `workers`.
  const auto run = [&](const std::string& out, bool workers) {
    return "\"run\": {\"out_dir\": \"" + dir.file(out) + "\", \"threads\": 1" + (workers ? ", \"nproc\": 2" : "") +
           "}, ";
  };
  const auto needs = [](const std::string& need) { return "\"needs\": [\"" + need + "\"], "; };
  // A need of two workers and a run of one: the need trains first with its own workers, then the run here.
  const auto need = write("need.json", run("need", true) + plain);
  const auto main_cfg = write("main.json", needs(need) + run("main", false) + plain);
  const auto r = train("--config " + main_cfg);
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK_THAT(r.output, Contains(need + ": 2 workers (run.nproc)") && Contains("trained " + need + " (2 workers)"));
  CHECK_THAT(fs::read_file(dir.file("need/train.log")), Contains("data parallel over 2 processes"));
  CHECK_THAT(fs::read_file(dir.file("main/train.log")), !Contains("data parallel"));
  // The same need trained by one process: the parameters agree as with --nproc 2.
  REQUIRE(train(regression(dir.file("one"), 60)).status == 0);
  CHECK(max_difference(final_model(dir.file("one")), final_model(dir.file("need"))).first < 1e-5);
  // The run's own run.nproc, and --nproc over it.
  const auto two = train(regression(dir.file("two"), 20, "--set run.nproc=2"));
  INFO(two.output);
  REQUIRE(two.status == 0);
  CHECK_THAT(fs::read_file(dir.file("two/train.log")), Contains("data parallel over 2 processes"));
  const auto one = train("--nproc 1 " + regression(dir.file("over"), 20, "--set run.nproc=2"));
  REQUIRE(one.status == 0);
  CHECK_THAT(fs::read_file(dir.file("over/train.log")), !Contains("data parallel"));
  // A need whose workers fail: the run stops with their status and says which need it was.
  const auto bad = write("bad.json", run("bad", true) + "\"data\": {\"batch_size\": 1}, " + plain);
  const auto stops = write("stops.json", needs(bad) + run("stops", false) + plain);
  const auto failed = train("--config " + stops);
  INFO(failed.output);
  CHECK(failed.status == 2);
  CHECK_THAT(failed.output, Contains("a batch of 1 items cannot be split over 2 data parallel processes") &&
                                Contains("error: " + bad + ": its 2 workers (run.nproc) stopped with status 2"));
  CHECK_FALSE(fs::exists(dir.file("stops/checkpoints")));
}

TEST_CASE("a checkpoint resumes at another world size: 1 -> 2 and 2 -> 1", "[distributed]") {
  test::TempDir dir("dist-resume");
  REQUIRE(train(regression(dir.file("straight"), 160)).status == 0);
  // 1 process to step 80, then 2 processes to 160; and the other way round.
  REQUIRE(train(regression(dir.file("up"), 80)).status == 0);
  const auto up = train("--nproc 2 " + regression(dir.file("up"), 160));
  INFO(up.output);
  REQUIRE(up.status == 0);
  CHECK_THAT(up.output, Contains("trained 160 steps (80 this run)"));
  REQUIRE(train("--nproc 2 " + regression(dir.file("down"), 80)).status == 0);
  const auto down = train(regression(dir.file("down"), 160));
  INFO(down.output);
  REQUIRE(down.status == 0);
  CHECK_THAT(down.output, Contains("trained 160 steps (80 this run)"));
  const auto straight = final_model(dir.file("straight"));
  CHECK(max_difference(straight, final_model(dir.file("up"))).first < 1e-5);
  CHECK(max_difference(straight, final_model(dir.file("down"))).first < 1e-5);
  // The checkpoint of a 2-process job keeps both ranks' generator streams.
  const auto state = read_checkpoint_state(fs::parent_dir(final_model(dir.file("up"))));
  CHECK(state.world_size == 2);
  CHECK(state.rank_rngs.size() == 1);
}

TEST_CASE("resuming at the same world size is exact, dropout streams of every rank included", "[distributed]") {
  test::TempDir dir("dist-exact");
  const std::string dropout = "--set model.dropout=0.1";
  REQUIRE(train("--nproc 2 " + regression(dir.file("straight"), 120, dropout)).status == 0);
  REQUIRE(train("--nproc 2 " + regression(dir.file("resumed"), 60, dropout)).status == 0);
  const auto r = train("--nproc 2 " + regression(dir.file("resumed"), 120, dropout));
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK_THAT(r.output, Contains("trained 120 steps (60 this run)"));
  const auto [diff, n] = max_difference(final_model(dir.file("straight")), final_model(dir.file("resumed")));
  CHECK(n == 6);
  CHECK(diff == 0.0);
}

TEST_CASE("a tokenizer trains alike on 1 and 2 ranks: data init, usage counts and re-initialisation are shared",
          "[distributed]") {
  test::TempDir dir("dist-tokenizer");
  const auto world = test::run_command(test::program("ude2-data") + " synth --out " + dir.file("world") +
                                       " --domains text --clips 24 --seed 3");
  INFO(world.output);
  REQUIRE(world.status == 0);
  // Windows shorter than every clip, so every row of every batch is real and the loss means split evenly.
  const std::string cfg =
      "--config configs/tokenizers/torso_text.json --skip-needs --set run.threads=1 --set train.max_steps=24 "
      "--set train.log_every=8 --set train.validate_every=0 --set train.checkpoint_every=0 "
      "--set data.window.length=32 --set data.window.batch_size=8 --set model.width=32 --set model.res_blocks=1 "
      "--set model.refiner_channels=[16,32,64] --set model.quantizer.codebook_size=32 --set model.quantizer.dim=16 "
      "--set model.quantizer.usage_window=4 --set model.quantizer.reinit.every=8 "
      "--set 'data.datasets=[{\"kind\":\"synth\",\"root\":\"" +
      dir.file("world") + "\"}]' ";
  const auto one = train(cfg + "--set run.out_dir=" + dir.file("one"));
  INFO(one.output);
  REQUIRE(one.status == 0);
  const auto two = train("--nproc 2 " + cfg + "--set run.out_dir=" + dir.file("two"));
  INFO(two.output);
  REQUIRE(two.status == 0);
  const auto [diff, n] = max_difference(final_model(dir.file("one")), final_model(dir.file("two")));
  INFO("max |difference| " << diff << " over " << n << " tensors");
  CHECK(n > 20);
  CHECK(diff <
        1e-4);  // measured 1.6e-6 (24 steps, the codebook drawn from data, re-initialisation due at steps 8, 16, 24)
}

TEST_CASE("a rank that dies or hangs ends the job on every rank within the timeout", "[distributed]") {
  test::TempDir dir("dist-fail");
  // Two ranks started by hand, the torchrun way; rank 1 is killed (or stopped) once both are training.
  const auto run_pair = [&](const std::string& how) {
    const std::string args = regression(dir.file(how), 100000000, "--set run.distributed.timeout_s=10");
    const std::string env = "WORLD_SIZE=2 MASTER_ADDR=127.0.0.1 MASTER_PORT=$((20000 + $$ % 20000)) ";
    const std::string script =
        env + "RANK=0 " + test::program("ude2-train") + " " + args + " > " + dir.file(how + "0.log") +
        " 2>&1 & p0=$!; " + env + "RANK=1 " + test::program("ude2-train") + " " + args + " > " +
        dir.file(how + "1.log") + " 2>&1 & p1=$!; " + "for i in $(seq 100); do grep -q 'Up. 100 ' " +
        dir.file(how + "0.log") + " && break; sleep 0.1; done; " + "start=$(date +%s.%N); kill -" +
        (how == "kill" ? "KILL" : "STOP") + " $p1; wait $p0; s=$?; " +
        "end=$(date +%s.%N); kill -KILL $p1 2>/dev/null; wait $p1 2>/dev/null; " +
        "echo status=$s seconds=$(awk \"BEGIN { print $end - $start }\")";
    return test::run_command(script);
  };
  for (const std::string how : {"kill", "stop"}) {
    const auto r = run_pair(how);
    const std::string log0 = fs::read_file(dir.file(how + "0.log"));
    INFO(how << ": " << r.output << "\nrank 0:\n" << log0);
    CHECK_THAT(r.output, Contains("status=4"));
    const double secs = std::stod(r.output.substr(r.output.find("seconds=") + 8));
    CHECK(secs < 10.0 + 5.0);
    CHECK_THAT(log0, Contains("error: distributed:") && Contains("rank 0 of 2"));
  }
}

TEST_CASE("distributed and device mistakes exit 2 with one line", "[distributed][errors]") {
  test::TempDir dir("dist-errors");
  const auto one_line = [](const test::CommandResult& r, const std::string& must) {
    INFO(r.output);
    CHECK(r.status == 2);
    CHECK(std::count(r.output.begin(), r.output.end(), '\n') == 1);
    CHECK_THAT(r.output, Contains(must));
  };
  one_line(train(regression(dir.file("cuda"), 10, "--set run.device=cuda")), "run.device = 'cuda': this LibTorch");
  one_line(train(regression(dir.file("cuda"), 10, "--set run.device=gpu")), "expected cpu, cuda or cuda:N");
  one_line(test::run_command("WORLD_SIZE=2 RANK=2 " + test::program("ude2-train") + " " +
                             regression(dir.file("e"), 10)),
           "RANK = '2': expected an integer in [0, 1]");
  one_line(test::run_command("WORLD_SIZE=2 " + test::program("ude2-train") + " " + regression(dir.file("e"), 10)),
           "RANK: not set");
  // A global batch smaller than the world: every rank says so, the launcher passes the status on.
  const auto small = train("--nproc 2 " + regression(dir.file("small"), 10, "--set data.batch_size=1"));
  INFO(small.output);
  CHECK(small.status == 2);
  CHECK_THAT(small.output, Contains("a batch of 1 items cannot be split over 2 data parallel processes"));
  CHECK_FALSE(fs::exists(dir.file("small/checkpoints")));
}

TEST_CASE("the ranks take disjoint parts of every global batch: their examples add up to it", "[distributed]") {
  // Averaged gradients hide a missing shard: each rank on the whole batch gives the mean of one process on it,
  // so the parameters of the test above would still agree. The examples each rank's steps read, summed over the
  // ranks (train/examples), equal the global batch only when the parts are disjoint and complete; with the test
  // above (the same parameters as one process) this also rules out two ranks on the same half.
  test::TempDir dir("dist-disjoint");
  const auto examples = [](const std::string& run) {
    std::vector<double> v;
    std::ifstream metrics(run + "/metrics.jsonl");
    for (std::string line; std::getline(metrics, line);) {
      const Json j = Json::parse(line);
      if (j.value("name", "") == "train/examples") v.push_back(j.at("value").get<double>());
    }
    return v;
  };
  for (const int batch : {32, 31}) {  // 31: parts of 15 and 16
    const std::string run = dir.file("b" + std::to_string(batch));
    const auto r =
        train("--nproc 2 " +
              regression(run, 20, "--set data.batch_size=" + std::to_string(batch) + " --set train.log_every=10"));
    INFO(r.output);
    REQUIRE(r.status == 0);
    CHECK(examples(run) == std::vector<double>{double(batch), double(batch)});  // steps 10 and 20
  }
  // One process reads the whole batch.
  const auto one = train(regression(dir.file("one"), 10, "--set data.batch_size=32 --set train.log_every=10"));
  REQUIRE(one.status == 0);
  CHECK(examples(dir.file("one")) == std::vector<double>{32.0});
}

TEST_CASE("one decision of how many local workers a run starts, for ude2-train and its needs", "[distributed]") {
  const char* before = std::getenv("WORLD_SIZE");
  const std::string saved = before ? before : "";
  ::unsetenv("WORLD_SIZE");
  CHECK(cli::local_workers(0, 2) == 2);  // the config's run.nproc
  CHECK(cli::local_workers(3, 2) == 3);  // --nproc wins
  CHECK(cli::local_workers(0, 1) == 1);  // train here
  ::setenv("WORLD_SIZE", "2", 1);        // a rank of a job (torchrun, or --nproc's workers)
  CHECK(cli::local_workers(0, 2) == 1);  // run.nproc means nothing inside a job
  CHECK(cli::local_workers(1, 2) == 1);
  CHECK_THAT(test::error_of([] { cli::local_workers(2, 1); }),
             Contains("--nproc: WORLD_SIZE is set already (this process is a rank of a job)"));
  if (before) ::setenv("WORLD_SIZE", saved.c_str(), 1);
  else ::unsetenv("WORLD_SIZE");
}
