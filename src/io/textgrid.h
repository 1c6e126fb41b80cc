// Praat TextGrid files: the word alignments that come with BEAT speech.
// Reads the long ("ooTextFile" with "xmin = ..." labels) and the short (bare values) text formats, in
// UTF-8 (with or without BOM) and UTF-16 LE/BE (with BOM); text comes out as UTF-8. Writes the long format.
#pragma once

#include <string>
#include <vector>

namespace ude2::io {

struct TextGridInterval {
  double xmin = 0;   // seconds
  double xmax = 0;   // seconds
  std::string text;  // as in the file ("" for silence), '""' unescaped
};

struct TextGridPoint {
  double time = 0;  // seconds
  std::string mark;
};

struct TextGridTier {
  enum class Kind { interval, point };  // IntervalTier, TextTier
  Kind kind = Kind::interval;
  std::string name;
  double xmin = 0;
  double xmax = 0;
  std::vector<TextGridInterval> intervals;  // IntervalTier only
  std::vector<TextGridPoint> points;        // TextTier only
};

struct TextGrid {
  std::string path;  // where it was read from (for messages)
  double xmin = 0;
  double xmax = 0;
  std::vector<TextGridTier> tiers;
  // The first tier called `name`; nullptr when none is.
  const TextGridTier* find_tier(const std::string& name) const;
};

TextGrid read_textgrid(const std::string& path);
// Parse TextGrid bytes; `path` names them in errors ("PATH: line N: ...").
TextGrid parse_textgrid(const std::string& bytes, const std::string& path);
// The long text format, UTF-8; written atomically.
void write_textgrid(const std::string& path, const TextGrid& tg);

// The non-empty (not blank) intervals of the first interval tier whose name contains "word" (any case:
// "words", "Word"), or of the first interval tier when none does. UserError when there is no interval tier.
std::vector<TextGridInterval> words(const TextGrid& tg);

}  // namespace ude2::io
