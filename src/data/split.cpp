#include "data/split.h"

#include <algorithm>

#include <torch/torch.h>

#include "core/error.h"

namespace ude2 {

SplitRefs split_refs(const SplitQuery& q) {
  if (q.datasets.empty()) throw UserError(q.where + ": empty; expected at least one dataset");
  SplitRefs s;
  for (size_t i = 0; i < q.datasets.size(); ++i) {
    DatasetOptions o = q.datasets[i];
    if (q.load_audio) o.load_audio = *q.load_audio;
    if (o.kind == "synth" && o.domains.empty())
      for (Domain d : q.synth_domains.empty() ? q.domains : q.synth_domains) o.domains.push_back(domain_name(d));
    s.datasets.push_back(open_dataset(o, q.where + "[" + std::to_string(i) + "]"));
    for (auto r : s.datasets.back()->split(q.split))
      if (std::find(q.domains.begin(), q.domains.end(), r.domain) != q.domains.end()) {
        r.source = static_cast<int64_t>(i);
        s.refs.emplace_back(s.datasets.back().get(), std::move(r));
      }
  }
  if (q.max_clips > 0 && static_cast<int64_t>(s.refs.size()) > q.max_clips)
    s.refs.resize(static_cast<size_t>(q.max_clips));
  return s;
}

std::vector<Sample> load_split(const SplitQuery& q) {
  return load_split<Sample>(q, [](Sample&& s, const SampleRef&) { return std::move(s); });
}

}  // namespace ude2
