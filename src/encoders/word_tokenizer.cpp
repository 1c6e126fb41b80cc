#include "encoders/word_tokenizer.h"

#include <algorithm>
#include <map>
#include <sstream>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"

namespace ude2::encoders {

namespace {
bool word_char(unsigned char c) { return std::isalnum(c) != 0 || c >= 0x80; }
const char* const kHeader = "ude2-word-vocab 1";
}  // namespace

std::vector<std::string> WordTokenizer::split(const std::string& text) {
  std::vector<std::string> words;
  std::string current;
  for (size_t i = 0; i < text.size(); ++i) {
    const auto c = static_cast<unsigned char>(text[i]);
    if (word_char(c)) {
      current += static_cast<char>(c < 0x80 ? std::tolower(c) : c);
    } else if (c == '\'' && !current.empty() && i + 1 < text.size() &&
               word_char(static_cast<unsigned char>(text[i + 1]))) {
      current += '\'';  // word-internal apostrophe: "don't"
    } else if (!current.empty()) {
      words.push_back(current);
      current.clear();
    }
  }
  if (!current.empty()) words.push_back(current);
  return words;
}

WordTokenizer WordTokenizer::build(const std::vector<std::string>& captions, const WordVocabOptions& options) {
  if (options.min_count < 1)
    throw UserError("word vocabulary: min_count must be >= 1, got " + std::to_string(options.min_count));
  if (options.max_size < 0)
    throw UserError("word vocabulary: max_size must be >= 0, got " + std::to_string(options.max_size));
  std::map<std::string, int64_t> counts;
  for (const auto& c : captions)
    for (const auto& w : split(c)) ++counts[w];
  std::vector<std::pair<std::string, int64_t>> sorted(counts.begin(), counts.end());
  std::stable_sort(sorted.begin(), sorted.end(), [](const auto& a, const auto& b) { return a.second > b.second; });
  WordTokenizer t;
  for (const auto& [w, n] : sorted) {
    if (n < options.min_count) break;
    if (options.max_size > 0 && static_cast<int64_t>(t.words_.size()) >= options.max_size) break;
    t.ids_.emplace(w, kSpecials + static_cast<int64_t>(t.words_.size()));
    t.words_.push_back(w);
    t.counts_.push_back(n);
  }
  return t;
}

void WordTokenizer::save(const std::string& path) const {
  std::string out = std::string(kHeader) + "\n";
  for (size_t i = 0; i < words_.size(); ++i) out += words_[i] + "\t" + std::to_string(counts_[i]) + "\n";
  fs::write_file_atomic(path, out);
}

WordTokenizer WordTokenizer::load(const std::string& path) {
  std::stringstream in(fs::read_file(path));
  std::string line;
  if (!std::getline(in, line) || line != kHeader)
    throw UserError(file_error(path, "not a word vocabulary (expected the first line " + quote(kHeader) + ")"));
  WordTokenizer t;
  int64_t number = 1;
  while (std::getline(in, line)) {
    ++number;
    if (line.empty()) continue;
    const size_t tab = line.find('\t');
    int64_t count = 0;
    std::string word = line.substr(0, tab);
    bool ok = tab != std::string::npos && tab > 0;
    if (ok) {
      try {
        size_t used = 0;
        count = std::stoll(line.substr(tab + 1), &used);
        ok = used == line.size() - tab - 1 && count >= 0;
      } catch (const std::exception&) {
        ok = false;
      }
    }
    if (!ok)
      throw UserError(file_error(path, "line " + std::to_string(number) + " " + quote(line) +
                                           ": expected \"word<TAB>count\""));
    if (!t.ids_.emplace(word, kSpecials + static_cast<int64_t>(t.words_.size())).second)
      throw UserError(file_error(path, "line " + std::to_string(number) + ": word " + quote(word) + " appears twice"));
    t.words_.push_back(word);
    t.counts_.push_back(count);
  }
  return t;
}

std::vector<int64_t> WordTokenizer::encode(const std::string& text, int64_t max_length) const {
  std::vector<int64_t> ids{kBos};
  for (const auto& w : split(text)) ids.push_back(id(w));
  ids.push_back(kEos);
  if (max_length > 0 && static_cast<int64_t>(ids.size()) > max_length) {
    ids.resize(static_cast<size_t>(std::max<int64_t>(max_length, 1)));
    ids.back() = kEos;
  }
  return ids;
}

WordTokenizer::Batch WordTokenizer::encode_batch(const std::vector<std::string>& texts, int64_t max_length) const {
  std::vector<std::vector<int64_t>> all;
  size_t longest = 1;
  for (const auto& t : texts) {
    all.push_back(encode(t, max_length));
    longest = std::max(longest, all.back().size());
  }
  const auto b = static_cast<int64_t>(texts.size());
  Batch out{torch::full({b, static_cast<int64_t>(longest)}, kPad, torch::kInt64),
            torch::zeros({b, static_cast<int64_t>(longest)}, torch::kBool)};
  auto ids = out.ids.accessor<int64_t, 2>();
  auto mask = out.mask.accessor<bool, 2>();
  for (int64_t i = 0; i < b; ++i) {
    const auto& row = all[static_cast<size_t>(i)];
    for (size_t t = 0; t < row.size(); ++t) {
      ids[i][static_cast<int64_t>(t)] = row[t];
      mask[i][static_cast<int64_t>(t)] = true;
    }
  }
  return out;
}

const std::string& WordTokenizer::word(int64_t id) const {
  static const std::string specials[kSpecials] = {"<pad>", "<unk>", "<bos>", "<eos>"};
  if (id >= 0 && id < kSpecials) return specials[id];
  if (id < 0 || id >= size())
    throw UserError("word id " + std::to_string(id) + " is out of range 0.." + std::to_string(size() - 1));
  return words_[static_cast<size_t>(id - kSpecials)];
}

int64_t WordTokenizer::id(const std::string& word) const {
  auto it = ids_.find(word);
  return it == ids_.end() ? kUnk : it->second;
}

}  // namespace ude2::encoders
