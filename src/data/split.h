// The one loading loop: open the datasets of a config, take one split's clips of some domains, and parse them
// on background threads, handing them back in order. The tokenizer, generator, evaluator and table code all
// load through it; each then cuts windows or segments of its own (crop_condition cuts a clip's audio).
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "data/dataset.h"
#include "data/windows.h"

namespace ude2 {

struct SplitQuery {
  std::vector<DatasetOptions> datasets;  // the config's data.datasets
  std::string where = "data.datasets";   // their config key, for errors ("data.datasets[1]: ...")
  std::string split;                     // train, val or test
  std::vector<Domain> domains;           // the clips kept: those of these domains
  std::vector<Domain> synth_domains;     // what a synth dataset with no domains of its own generates
                                         // (empty: `domains`)
  std::optional<bool> load_audio;        // decode each clip's audio into Condition::waveform (unset: each
                                         // dataset's own load_audio)
  int64_t max_clips = 0;                 // keep the first max_clips clips of the split (0: all)
  int64_t workers = 1;                   // parsing threads
  int64_t depth = 8;                     // clips parsed ahead of the consumer
};

// The clips of a query, in dataset order then the split's order, with the datasets that parse them.
// UserError when `datasets` is empty, or from open_dataset naming the dataset's key.
struct SplitRefs {
  std::vector<std::unique_ptr<Dataset>> datasets;
  std::vector<std::pair<const Dataset*, SampleRef>> refs;
};
SplitRefs split_refs(const SplitQuery& q);

// For every clip of the query, in order: make(sample, ref) on one of q.workers background threads (at most
// q.depth clips ahead), then use(result, ref) on the calling thread. An exception from parsing or from `make`
// is rethrown for its clip. Returns the number of clips.
template <class T, class Make, class Use>
int64_t for_each_sample(const SplitQuery& q, Make make, Use use) {
  const SplitRefs s = split_refs(q);
  const auto n = static_cast<int64_t>(s.refs.size());
  Prefetcher<T> loader(
      n,
      [&](int64_t i) {
        const auto& [ds, ref] = s.refs[static_cast<size_t>(i)];
        return make(ds->load(ref), ref);
      },
      q.depth, q.workers);
  for (const auto& r : s.refs) use(loader.next(), r.second);
  return n;
}

// The same, collected: make(sample, ref) of every clip, in order.
template <class T, class Make>
std::vector<T> load_split(const SplitQuery& q, Make make) {
  std::vector<T> out;
  for_each_sample<T>(q, make, [&](T&& x, const SampleRef&) { out.push_back(std::move(x)); });
  return out;
}

// Every clip's sample, in order.
std::vector<Sample> load_split(const SplitQuery& q);

}  // namespace ude2
