#include <catch2/catch.hpp>
#include <functional>

#include "core/error.h"
#include "core/fs.h"
#include "helpers.h"
#include "io/textgrid.h"

using namespace ude2;
using ude2::test::error_of;
using Catch::Matchers::Contains;

namespace {

// A BEAT-like alignment (Montreal Forced Aligner output: a words tier and a phones tier), long format,
// with a non-ASCII word and an escaped quote.
const std::string kLong = R"(File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0 
xmax = 2.48 
tiers? <exists> 
size = 2 
item []: 
    item [1]:
        class = "IntervalTier" 
        name = "words" 
        xmin = 0 
        xmax = 2.48 
        intervals: size = 6 
        intervals [1]:
            xmin = 0 
            xmax = 0.31 
            text = "" 
        intervals [2]:
            xmin = 0.31 
            xmax = 0.62 
            text = "i" 
        intervals [3]:
            xmin = 0.62 
            xmax = 1.05 
            text = "love" 
        intervals [4]:
            xmin = 1.05 
            xmax = 1.6 
            text = "café" 
        intervals [5]:
            xmin = 1.6 
            xmax = 2.2 
            text = "say ""hi""" 
        intervals [6]:
            xmin = 2.2 
            xmax = 2.48 
            text = "   " 
    item [2]:
        class = "IntervalTier" 
        name = "phones" 
        xmin = 0 
        xmax = 2.48 
        intervals: size = 2 
        intervals [1]:
            xmin = 0 
            xmax = 0.31 
            text = "" 
        intervals [2]:
            xmin = 0.31 
            xmax = 2.48 
            text = "AY1" 
)";

// The same grid in the short format (values only), plus a point tier.
const std::string kShort = R"(File type = "ooTextFile"
Object class = "TextGrid"

0
2.48
<exists>
3
"IntervalTier"
"phones"
0
2.48
2
0
0.31
""
0.31
2.48
"AY1"
"IntervalTier"
"Words"
0
2.48
6
0
0.31
""
0.31
0.62
"i"
0.62
1.05
"love"
1.05
1.6
"café"
1.6
2.2
"say ""hi"""
2.2
2.48
"   "
"TextTier"
"beats"
0
2.48
2
0.5
"b1"
1.25e0
"b2"
)";

std::string utf16(const std::string& utf8, bool little) {
  // The test strings are ASCII plus "é" (U+00E9); enough to check the decoder's byte order and BOM handling.
  std::string out = little ? std::string("\xFF\xFE", 2) : std::string("\xFE\xFF", 2);
  for (size_t i = 0; i < utf8.size(); ++i) {
    unsigned cp = static_cast<unsigned char>(utf8[i]);
    if (cp == 0xC3) cp = 0xC0 | (static_cast<unsigned char>(utf8[++i]) & 0x3F);
    const char lo = static_cast<char>(cp & 0xFF), hi = static_cast<char>(cp >> 8);
    out += little ? std::string{lo, hi} : std::string{hi, lo};
  }
  return out;
}

void check_words(const std::vector<io::TextGridInterval>& w) {
  REQUIRE(w.size() == 4);  // "" and "   " are silence
  CHECK(w[0].text == "i");
  CHECK(w[0].xmin == 0.31);
  CHECK(w[0].xmax == 0.62);
  CHECK(w[1].text == "love");
  CHECK(w[2].text == "caf\xC3\xA9");
  CHECK(w[2].xmin == 1.05);
  CHECK(w[3].text == "say \"hi\"");
  CHECK(w[3].xmax == 2.2);
}

}  // namespace

TEST_CASE("textgrid: the long format reads tiers, intervals and words", "[textgrid]") {
  test::TempDir dir("textgrid-long");
  const auto p = dir.write("2_scott_0_1_1.TextGrid", kLong);
  const auto tg = io::read_textgrid(p);
  CHECK(tg.path == p);
  CHECK(tg.xmin == 0);
  CHECK(tg.xmax == 2.48);
  REQUIRE(tg.tiers.size() == 2);
  CHECK(tg.tiers[0].name == "words");
  CHECK(tg.tiers[0].kind == io::TextGridTier::Kind::interval);
  REQUIRE(tg.tiers[0].intervals.size() == 6);
  CHECK(tg.tiers[0].intervals[0].text.empty());
  CHECK(tg.tiers[0].intervals[5].text == "   ");
  CHECK(tg.tiers[1].name == "phones");
  CHECK(tg.tiers[1].intervals[1].text == "AY1");
  CHECK(tg.find_tier("phones") == &tg.tiers[1]);
  CHECK(tg.find_tier("nope") == nullptr);
  check_words(io::words(tg));
}

TEST_CASE("textgrid: the short format gives the same grid; point tiers; 'words' found by name", "[textgrid]") {
  const auto tg = io::parse_textgrid(kShort, "short.TextGrid");
  REQUIRE(tg.tiers.size() == 3);
  CHECK(tg.tiers[0].name == "phones");
  CHECK(tg.tiers[1].name == "Words");
  const auto& beats = tg.tiers[2];
  CHECK(beats.kind == io::TextGridTier::Kind::point);
  REQUIRE(beats.points.size() == 2);
  CHECK(beats.points[0].time == 0.5);
  CHECK(beats.points[0].mark == "b1");
  CHECK(beats.points[1].time == 1.25);
  // The first tier is "phones", but words() looks for a tier named like "words" first.
  check_words(io::words(tg));
}

TEST_CASE("textgrid: UTF-16 LE and BE with a BOM, and UTF-8 with a BOM", "[textgrid]") {
  for (bool little : {true, false}) {
    INFO((little ? "UTF-16 LE" : "UTF-16 BE"));
    const auto tg = io::parse_textgrid(utf16(kLong, little), "u16.TextGrid");
    REQUIRE(tg.tiers.size() == 2);
    check_words(io::words(tg));
  }
  const auto bom8 = io::parse_textgrid("\xEF\xBB\xBF" + kShort, "bom8.TextGrid");
  check_words(io::words(bom8));
  CHECK_THAT(error_of([] { io::parse_textgrid(utf16(kLong, true) + "x", "odd.TextGrid"); }),
             Contains("odd.TextGrid: line 1: UTF-16 file has an odd number of bytes"));
}

TEST_CASE("textgrid: words() falls back to the first interval tier, and needs one", "[textgrid]") {
  io::TextGrid tg;
  tg.path = "x.TextGrid";
  io::TextGridTier points;
  points.kind = io::TextGridTier::Kind::point;
  points.name = "words";  // a point tier is never the word tier
  tg.tiers.push_back(points);
  CHECK_THAT(error_of([&] { io::words(tg); }), Contains("x.TextGrid: no interval tier to take words from"));
  io::TextGridTier speaker;
  speaker.name = "speaker1";
  speaker.intervals = {{0, 1, "hello"}, {1, 2, ""}, {2, 3, "there"}};
  tg.tiers.push_back(speaker);
  const auto w = io::words(tg);
  REQUIRE(w.size() == 2);
  CHECK(w[1].text == "there");
  CHECK(w[1].xmin == 2);
}

TEST_CASE("textgrid: write then read gives the same grid", "[textgrid]") {
  test::TempDir dir("textgrid-write");
  const auto tg = io::parse_textgrid(kShort, "short.TextGrid");
  const auto p = dir.file("out.TextGrid");
  io::write_textgrid(p, tg);
  const auto back = io::read_textgrid(p);
  REQUIRE(back.tiers.size() == tg.tiers.size());
  for (size_t t = 0; t < tg.tiers.size(); ++t) {
    CHECK(back.tiers[t].name == tg.tiers[t].name);
    CHECK(back.tiers[t].kind == tg.tiers[t].kind);
    REQUIRE(back.tiers[t].intervals.size() == tg.tiers[t].intervals.size());
    for (size_t k = 0; k < tg.tiers[t].intervals.size(); ++k) {
      CHECK(back.tiers[t].intervals[k].xmin == tg.tiers[t].intervals[k].xmin);
      CHECK(back.tiers[t].intervals[k].xmax == tg.tiers[t].intervals[k].xmax);
      CHECK(back.tiers[t].intervals[k].text == tg.tiers[t].intervals[k].text);
    }
    REQUIRE(back.tiers[t].points.size() == tg.tiers[t].points.size());
    for (size_t k = 0; k < tg.tiers[t].points.size(); ++k) {
      CHECK(back.tiers[t].points[k].time == tg.tiers[t].points[k].time);
      CHECK(back.tiers[t].points[k].mark == tg.tiers[t].points[k].mark);
    }
  }
  const std::string text = fs::read_file(p);
  CHECK_THAT(text, Contains("File type = \"ooTextFile\"\nObject class = \"TextGrid\"\n"));
  CHECK_THAT(text, Contains("            xmax = 2.2 \n            text = \"say \"\"hi\"\"\" \n"));
  CHECK_THAT(text, Contains("        points: size = 2 \n"));
}

TEST_CASE("textgrid: malformed files name the file and the line", "[textgrid]") {
  auto replace = [](std::string s, const std::string& from, const std::string& to) {
    const auto at = s.find(from);
    REQUIRE(at != std::string::npos);
    return s.replace(at, from.size(), to);
  };
  // Line 29: "xmax = 1.6" of interval 4 becomes a word.
  CHECK_THAT(error_of([&] { io::parse_textgrid(replace(kLong, "xmax = 1.6 ", "xmax = \"oops\" "), "a.TextGrid"); }),
             Contains("a.TextGrid: line 29: expected a number (xmax of interval 4 of tier 1 'words'), found string "
                      "\"oops\""));
  CHECK_THAT(error_of([&] { io::parse_textgrid(replace(kLong, "xmax = 1.6 ", "xmax = 1.6.2 "), "b.TextGrid"); }),
             Contains("b.TextGrid: line 29: '1.6.2' is not a number"));
  CHECK_THAT(error_of([&] { io::parse_textgrid(replace(kLong, "xmax = 1.6 ", "xmax = 0.9 "), "c.TextGrid"); }),
             Contains("c.TextGrid: line 29: interval 4 of tier 1 'words' ends before it starts"));
  CHECK_THAT(error_of([&] { io::parse_textgrid(kShort + "\"open\n", "d.TextGrid"); }),
             Contains("d.TextGrid: line 51: unterminated string"));
  CHECK_THAT(error_of([&] { io::parse_textgrid(kLong.substr(0, kLong.find("intervals [5]")), "e.TextGrid"); }),
             Contains("e.TextGrid: line 31: expected a number (xmin of interval 5 of tier 1 'words'), found the end "
                      "of the file"));
  CHECK_THAT(error_of([&] { io::parse_textgrid(replace(kLong, "\"IntervalTier\"", "\"Tier\""), "f.TextGrid"); }),
             Contains("f.TextGrid: line 10: expected the class of tier 1"));
  CHECK_THAT(error_of([] { io::parse_textgrid("hello world", "g.TextGrid"); }),
             Contains("g.TextGrid: line 1: not a Praat TextGrid text file"));
  CHECK_THAT(error_of([] { io::parse_textgrid("ooBinaryFile\x08TextGrid", "h.TextGrid"); }),
             Contains("h.TextGrid: binary TextGrid files are not supported"));
  CHECK_THAT(error_of([&] { io::parse_textgrid(kShort + "\"extra\"\n", "i.TextGrid"); }),
             Contains("i.TextGrid: line 51: unexpected string \"extra\" after the last of 3 tiers"));
  CHECK_THAT(error_of([&] { io::read_textgrid("/nonexistent/x.TextGrid"); }), Contains("x.TextGrid: no such file"));
}
