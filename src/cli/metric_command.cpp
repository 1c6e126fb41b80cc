#include "cli/metric_command.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <map>
#include <ostream>

#include "core/error.h"
#include "core/log.h"
#include "io/npy.h"
#include "metrics/dance_features.h"
#include "metrics/metrics.h"

namespace ude2::cli {

using namespace ude2::metrics;  // the metrics this command computes

namespace {

std::string shape_of(const torch::Tensor& t) { return std::string(c10::str(t.sizes())); }

// Levenshtein distance, for "did you mean".
size_t edit_distance(const std::string& a, const std::string& b) {
  std::vector<size_t> prev(b.size() + 1), cur(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) prev[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    cur[0] = i;
    for (size_t j = 1; j <= b.size(); ++j)
      cur[j] = std::min({prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (a[i - 1] == b[j - 1] ? 0 : 1)});
    std::swap(prev, cur);
  }
  return prev[b.size()];
}

std::string join_names() {
  std::string s;
  for (const auto& n : metric_names()) s += (s.empty() ? "" : ", ") + n;
  return s;
}

// An input file: the option it came from, its path, its tensor.
struct Input {
  std::string option, path;
  torch::Tensor t;
  std::string where() const { return option + " " + path; }
  // Rank `dims` (and the last dimension == last when > 0), else a UserError naming the file.
  const Input& dims(int64_t dims, const std::string& expected, int64_t last = 0) const {
    if (t.dim() != dims || (last > 0 && t.size(-1) != last) || t.numel() == 0)
      throw UserError(where() + ": shape " + shape_of(t) + ", expected " + expected);
    return *this;
  }
};

class Inputs {
 public:
  explicit Inputs(const MetricCommandArgs& args) : args_(args) {}
  bool has(const std::string& option) const { return !path_of(option).empty(); }
  Input get(const std::string& option, const std::string& what) const {
    const std::string path = path_of(option);
    if (path.empty()) throw UserError(args_.name + " needs " + option + " (" + what + ")");
    return Input{option, path, io::read_npy(path)};
  }

 private:
  std::string path_of(const std::string& option) const {
    if (option == "--a") return args_.a;
    if (option == "--b") return args_.b;
    return args_.labels;
  }
  const MetricCommandArgs& args_;
};

void same_rows(const Input& x, const Input& y) {
  if (x.t.size(0) != y.t.size(0))
    throw UserError(y.where() + ": " + std::to_string(y.t.size(0)) + " rows, but " + x.where() + " has " +
                    std::to_string(x.t.size(0)));
}

void same_cols(const Input& x, const Input& y) {
  if (x.t.size(-1) != y.t.size(-1))
    throw UserError(y.where() + ": feature size " + std::to_string(y.t.size(-1)) + ", but " + x.where() + " has " +
                    std::to_string(x.t.size(-1)));
}

Input labels_for(const Inputs& in, const Input& x) {
  Input l = in.get("--labels", "integer labels [N]");
  l.dims(1, "[N] = [" + std::to_string(x.t.size(0)) + "] integer labels");
  same_rows(x, l);
  if (l.t.is_floating_point())
    throw UserError(l.where() + ": labels must be integers, got " + std::string(c10::toString(l.t.scalar_type())));
  return l;
}

// A metric's printed values: label -> value, in order; `percent` values are fractions printed x100.
struct Line {
  std::string label;
  double scale = 1;
  int decimals = 4;
};

using Measure = std::function<std::vector<double>(uint64_t seed)>;

void print(std::ostream& out, const std::vector<Line>& lines, const Measure& measure, const MetricCommandArgs& args) {
  if (args.repeats <= 1) {
    const std::vector<double> v = measure(args.seed);
    for (size_t k = 0; k < lines.size(); ++k) {
      char buf[64];
      std::snprintf(buf, sizeof buf, "%.*f", lines[k].decimals, v[k] * lines[k].scale);
      out << lines[k].label << ": " << buf << "\n";
    }
    return;
  }
  const std::vector<Repeated> r = repeat_many(measure, args.repeats, args.seed);
  for (size_t k = 0; k < lines.size(); ++k)
    out << lines[k].label << ": " << format_ci(r[k], lines[k].decimals, lines[k].scale) << " (" << args.repeats
        << " repeats)\n";
}

std::vector<int64_t> beats_row(const torch::Tensor& row, double fps, const std::string& where) {
  const torch::Tensor d = row.to(torch::kDouble).contiguous();
  std::vector<int64_t> out;
  const double* p = d.data_ptr<double>();
  for (int64_t k = 0; k < d.numel(); ++k) {
    if (!std::isfinite(p[k])) throw UserError(where + ": non-finite beat");
    if (p[k] < 0) continue;  // padding
    if (fps > 0) {
      out.push_back(static_cast<int64_t>(std::llround(p[k] * fps)));
    } else {
      if (p[k] != std::round(p[k]))
        throw UserError(where + ": beat " + std::to_string(p[k]) +
                        " is not a frame index (give --fps F when the beats are in seconds)");
      out.push_back(static_cast<int64_t>(p[k]));
    }
  }
  return out;
}

// One metric of the command: its name, the files it reads (for --help and errors), whether it draws random
// numbers (only those may be repeated), and how it reads its inputs and prints. Adding a metric is one entry.
struct MetricEntry {
  const char* name;
  const char* inputs;
  bool random;
  std::function<void(const Inputs& in, const MetricCommandArgs& args, std::ostream& out)> run;
};

Measure constant(double v) {
  return [v](uint64_t) { return std::vector<double>{v}; };
}

void run_r_precision(const Inputs& in, const MetricCommandArgs& args, std::ostream& out, bool matching_only) {
  const Input a = in.get("--a", "text embeddings [N, D]"), b = in.get("--b", "motion embeddings [N, D]");
  a.dims(2, "text embeddings [N, D]");
  b.dims(2, "motion embeddings [N, D]");
  same_rows(a, b);
  same_cols(a, b);
  if (args.batch < 2) throw UserError("--batch: must be >= 2, got " + std::to_string(args.batch));
  if (a.t.size(0) < args.batch)
    throw UserError(a.where() + ": " + std::to_string(a.t.size(0)) + " pairs, fewer than one batch of " +
                    std::to_string(args.batch));
  const int64_t batch = args.batch;
  if (matching_only) {
    print(
        out, {{"matching_score"}},
        [&](uint64_t s) { return std::vector<double>{r_precision(a.t, b.t, batch, s).matching_score}; }, args);
    return;
  }
  std::vector<Line> lines;
  for (int k = 1; k <= 5; ++k) lines.push_back({"r_precision top-" + std::to_string(k) + " (%)", 100, 2});
  lines.push_back({"matching_score"});
  print(
      out, lines,
      [&](uint64_t s) {
        const RPrecision r = r_precision(a.t, b.t, batch, s);
        std::vector<double> v(r.top.begin(), r.top.end());
        v.push_back(r.matching_score);
        return v;
      },
      args);
}

void run_class_accuracy(const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
  const std::string& name = args.name;
  if (name == "id_acc" && in.has("--b")) {
    const Input a = in.get("--a", "embeddings [N, D]"), c = in.get("--b", "cluster centres [C, D]");
    a.dims(2, "embeddings [N, D]");
    c.dims(2, "cluster centres [C, D]");
    same_cols(a, c);
    const Input l = labels_for(in, a);
    print(out, {{name + " (%)", 100, 2}}, constant(nearest_centre_accuracy(a.t, c.t, l.t)), args);
    return;
  }
  const Input a = in.get("--a", "logits [N, C]");
  a.dims(2, "logits [N, C]");
  const Input l = labels_for(in, a);
  print(out, {{name + " (%)", 100, 2}}, constant(accuracy(a.t, l.t)), args);
}

const std::vector<MetricEntry>& metric_table() {
  static const std::vector<MetricEntry> table = {
      {"bailando", "--a ground truth [N, 104]  --b generated [M, 104] (ude2-data bailando-features)", false,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         const char* what = "Bailando features [N, 104] (72 kinetic, 32 geometric; ude2-data bailando-features)";
         const Input a = in.get("--a", what), b = in.get("--b", what);
         a.dims(2, what, 104);
         b.dims(2, what, 104);
         for (const Input* x : {&a, &b})
           if (x->t.size(0) < 2) throw UserError(x->where() + ": 1 motion; FID and diversity need at least 2");
         const int64_t flat = ude2::metrics::constant_columns(a.t);
         if (flat > 0)
           ude2::log::warn("metric",
                           "{}: {} of the 104 features do not vary over the ground truth; Bailando's "
                           "normalisation divides them by 1e-10, and FID and Div grow with them",
                           a.where(), flat);
         const auto q = ude2::metrics::bailando_quality(a.t.narrow(1, 0, 72), a.t.narrow(1, 72, 32),
                                                        b.t.narrow(1, 0, 72), b.t.narrow(1, 72, 32));
         print(
             out, {{"fid_k"}, {"fid_g"}, {"div_k"}, {"div_g"}, {"div_k (ground truth)"}, {"div_g (ground truth)"}},
             [q](uint64_t) { return std::vector<double>{q.fid_k, q.fid_g, q.div_k, q.div_g, q.div_k_gt, q.div_g_gt}; },
             args);
       }},
      {"fid", "--a [N, D]  --b [M, D]", false,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         const Input a = in.get("--a", "features [N, D]"), b = in.get("--b", "features [M, D]");
         a.dims(2, "features [N, D]");
         b.dims(2, "features [M, D]");
         same_cols(a, b);
         print(out, {{"fid"}}, constant(fid(a.t, b.t)), args);
       }},
      {"diversity", "--a [N, D]  (--pairs, default 300)", true,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         const Input a = in.get("--a", "features [N, D]");
         a.dims(2, "features [N, D]");
         const int64_t pairs = args.pairs > 0 ? args.pairs : 300;
         if (a.t.size(0) < pairs)
           throw UserError(a.where() + ": " + std::to_string(a.t.size(0)) + " samples, diversity needs at least " +
                           std::to_string(pairs) + " (or a smaller --pairs)");
         print(
             out, {{"diversity"}}, [&](uint64_t s) { return std::vector<double>{diversity(a.t, pairs, s)}; }, args);
       }},
      {"multimodality", "--a [C, G, D], or --a [N, D] --labels [N]  (--pairs, default 10)", true,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         const Input a = in.get("--a", "features [C, G, D] or [N, D] with --labels");
         const int64_t pairs = args.pairs > 0 ? args.pairs : 10;
         Measure f;
         if (in.has("--labels")) {
           a.dims(2, "features [N, D] (with --labels)");
           const Input l = labels_for(in, a);
           f = [&a, l, pairs](uint64_t s) { return std::vector<double>{multimodality_grouped(a.t, l.t, pairs, s)}; };
         } else {
           a.dims(3, "features [C, G, D]: G generations for each of C conditions (or [N, D] with --labels)");
           if (a.t.size(1) < pairs)
             throw UserError(a.where() + ": " + std::to_string(a.t.size(1)) +
                             " generations per condition, needs at least " + std::to_string(pairs) +
                             " (or a smaller --pairs)");
           f = [&a, pairs](uint64_t s) { return std::vector<double>{multimodality(a.t, pairs, s)}; };
         }
         print(out, {{"multimodality"}}, f, args);
       }},
      {"r_precision", "--a text [N, D]  --b motion [N, D]  (--batch, default 32): top-1..5 (%) and the matching score",
       true,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         run_r_precision(in, args, out, false);
       }},
      {"matching_score", "as r_precision: the matching score only", true,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         run_r_precision(in, args, out, true);
       }},
      {"bas", "--a joints [T, J, 3] or [N, T, J, 3]  --b music beats [K] or [N, K] (frames, or seconds with --fps)",
       false,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         const Input a = in.get("--a", "joint positions [T, J, 3] or [N, T, J, 3]");
         const Input b = in.get("--b", "music beats [K] or [N, K]");
         if (!((a.t.dim() == 3 || a.t.dim() == 4) && a.t.size(-1) == 3 && a.t.size(-3) >= 2))
           throw UserError(a.where() + ": shape " + shape_of(a.t) +
                           ", expected joint positions [T, J, 3] or [N, T, J, 3]");
         const bool single = a.t.dim() == 3;
         if (single ? b.t.dim() != 1 : (b.t.dim() != 2 || b.t.size(0) != a.t.size(0)))
           throw UserError(b.where() + ": shape " + shape_of(b.t) + ", expected " +
                           (single ? std::string("[K] music beats")
                                   : "[" + std::to_string(a.t.size(0)) + ", K] music beats"));
         std::vector<torch::Tensor> clips;
         std::vector<std::vector<int64_t>> beats;
         for (int64_t i = 0; i < (single ? 1 : a.t.size(0)); ++i) {
           clips.push_back(single ? a.t : a.t[i]);
           beats.push_back(beats_row(single ? b.t : b.t[i], args.fps, b.where()));
           if (beats.back().empty()) throw UserError(b.where() + ": clip " + std::to_string(i) + " has no music beats");
         }
         print(out, {{"bas"}}, constant(bas_mean(clips, beats)), args);
       }},
      {"mdsc_acc", "--a logits [N, C]  --labels [N]  (%)", false, run_class_accuracy},
      {"retrieval_top1", "--a music [N, D]  --b dance [N, D]  (%, cosine)", false,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         const Input a = in.get("--a", "music embeddings [N, D]"), b = in.get("--b", "dance embeddings [N, D]");
         a.dims(2, "music embeddings [N, D]");
         b.dims(2, "dance embeddings [N, D]");
         same_rows(a, b);
         same_cols(a, b);
         print(out, {{"retrieval_top1 (%)", 100, 2}}, constant(retrieval_top1(a.t, b.t)), args);
       }},
      {"i2i", "--a embeddings [N, D]  --labels [N]  [--b centres [C, D]]", false,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         const Input a = in.get("--a", "embeddings [N, D]");
         a.dims(2, "embeddings [N, D]");
         const Input l = labels_for(in, a);
         torch::Tensor centres;
         if (in.has("--b")) {
           const Input c = in.get("--b", "cluster centres [C, D]");
           c.dims(2, "cluster centres [C, D]");
           same_cols(a, c);
           centres = c.t;
         }
         print(out, {{"i2i"}}, constant(i2i(a.t, l.t, centres)), args);
       }},
      {"simi", "--a [N, D]  --b [N, D]", false,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         const Input a = in.get("--a", "embeddings [N, D]"), b = in.get("--b", "paired embeddings [N, D]");
         a.dims(2, "embeddings [N, D]");
         b.dims(2, "paired embeddings [N, D]");
         same_rows(a, b);
         same_cols(a, b);
         print(out, {{"simi"}}, constant(mean_pair_cosine(a.t, b.t)), args);
       }},
      {"id_acc", "as mdsc_acc; with --b centres [C, D], --a are embeddings [N, D] classified by their nearest centre",
       false, run_class_accuracy},
      {"mpjpe", "--a pred [B, T, J, 3]  --b gt (same shape), metres: MPJPE, MPJVE, MPJAE", false,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         const Input a = in.get("--a", "predicted joints [B, T, J, 3]"),
                     b = in.get("--b", "ground-truth joints [B, T, J, 3]");
         a.dims(4, "predicted joint positions [B, T, J, 3] (metres)", 3);
         if (b.t.sizes() != a.t.sizes())
           throw UserError(b.where() + ": shape " + shape_of(b.t) + ", expected the shape of --a " + shape_of(a.t));
         const JointErrors e = joint_errors(a.t, b.t);
         const Measure f = [e](uint64_t) { return std::vector<double>{e.mpjpe, e.mpjve, e.mpjae}; };
         print(out, {{"mpjpe (m)", 1, 5}, {"mpjve (m/frame)", 1, 5}, {"mpjae (m/frame^2)", 1, 5}}, f, args);
       }},
      {"activation_rate", "--a usage counts [K]: the activation rate (%), active codes, perplexity", false,
       [](const Inputs& in, const MetricCommandArgs& args, std::ostream& out) {
         const Input a = in.get("--a", "code usage counts [K]");
         a.dims(1, "code usage counts [K]");
         const CodeUsage u = code_usage(a.t);
         const Measure f = [u](uint64_t) {
           return std::vector<double>{u.activation_rate, static_cast<double>(u.active), u.perplexity};
         };
         print(out, {{"activation_rate (%)", 100, 2}, {"active codes", 1, 0}, {"perplexity", 1, 2}}, f, args);
       }},
  };
  return table;
}

}  // namespace

const std::vector<std::string>& metric_names() {
  static const std::vector<std::string> names = [] {
    std::vector<std::string> v;
    for (const auto& m : metric_table()) v.push_back(m.name);
    return v;
  }();
  return names;
}

CLI::App* add_metric_subcommand(CLI::App& app, MetricCommandArgs& args) {
  std::string help = "compute one metric on .npy feature files:";
  for (const auto& m : metric_table()) help += std::string("\n  ") + m.name + ": " + m.inputs;
  auto* m = app.add_subcommand("metric", help);
  m->add_option("name", args.name, "metric: " + join_names())->required();
  m->add_option("--a", args.a, "first input (.npy)");
  m->add_option("--b", args.b, "second input (.npy)");
  m->add_option("--labels", args.labels, "integer labels (.npy)");
  m->add_option("--fps", args.fps, "bas: the beats in --b are seconds at this frame rate");
  m->add_option("--repeats", args.repeats, "repeat a random metric R times, print mean +- 1.96 sd / sqrt(R)");
  m->add_option("--seed", args.seed, "first seed");
  m->add_option("--pairs", args.pairs, "pairs for diversity (default 300) or multimodality (default 10)");
  m->add_option("--batch", args.batch, "R-precision batch size (default 32)");
  return m;
}

int run_metric_command(const MetricCommandArgs& args, std::ostream& out) {
  const auto& table = metric_table();
  const auto entry =
      std::find_if(table.begin(), table.end(), [&](const MetricEntry& m) { return args.name == m.name; });
  if (entry == table.end()) {
    std::string best;
    size_t best_d = std::string::npos;
    for (const auto& n : metric_names()) {
      const size_t d = edit_distance(args.name, n);
      if (d < best_d) best_d = d, best = n;
    }
    throw UserError("unknown metric " + quote(args.name) + " (did you mean " + quote(best) +
                    "?); known: " + join_names());
  }
  if (args.repeats < 1) throw UserError("--repeats: must be >= 1, got " + std::to_string(args.repeats));
  if (args.pairs < 0) throw UserError("--pairs: must be >= 1, got " + std::to_string(args.pairs));
  if (args.fps < 0 || !std::isfinite(args.fps)) throw UserError("--fps: must be > 0");
  if (!entry->random && args.repeats > 1) {
    std::string random;
    for (const auto& m : table)
      if (m.random) random += (random.empty() ? "" : ", ") + std::string(m.name);
    throw UserError(args.name + " is deterministic on fixed inputs: --repeats applies only to " + random);
  }
  entry->run(Inputs(args), args, out);
  return 0;
}

}  // namespace ude2::cli
