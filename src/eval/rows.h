// The rows that make motion: a tokenizer row reconstructs the ground-truth clips through a tokenizer set, a
// generator row samples a trained generator; and Fig. 11 of a table's generator rows.
#pragma once

#include <string>
#include <vector>

#include "eval/tables.h"

namespace ude2::eval {

// The motion of a "tokenizer" row (row.path: a tokenizer set or tokenizer directory, a tokenizer run, or a
// generator checkpoint's tokenizers/; reconstructions anchored at each clip's first root position and heading)
// or a "generator" row (row.path: a generator run or checkpoint; its config's "sample" section with row.sample's
// overrides; music and speech as long as their reference clip, text until the generator's EOS). The
// SourceFactory the programs pass to evaluate_table.
RowSource row_source(const EvalRowOptions& row, const std::string& domain);

// Fig. 11 of a text table: caption similarity as the text-motion model and each generator row's condition encoder
// (e_c, the embedding the semantic loss shapes) see o.figure_captions. Returns the PNG files written into `dir`.
std::vector<std::string> write_caption_figures(const EvalTableOptions& o, const std::string& dir);

}  // namespace ude2::eval
