// CLIP BPE: ids must equal OpenAI CLIP's tokenizer (clip.tokenize, truncate=True).
//
// Where the expected ids come from:
//  - kPublished: lists published by others who ran CLIP's tokenizer:
//    * openai/CLIP README and elixir-nx/bumblebee test/bumblebee/text/clip_tokenizer_test.exs
//      ("a photo of a cat" -> 49406 320 1125 539 320 2368 49407, "a photo of a dog" -> ... 1929 ...);
//    * huggingface/transformers tests/models/clip/test_tokenization_clip.py, integration_expected_token_ids for
//      openai/clip-vit-base-patch32 on the shared tokenizer test text (two versions of it: without and with the
//      emoji, the second published without start/end ids).
//  - kCases: 23 sentences (punctuation, numbers, apostrophes, hyphens, HTML entities, whitespace, accents,
//    Greek with a final sigma, Cyrillic, CJK, Hangul, emoji, special tokens in the text, superscripts and
//    Arabic-Indic digits, input longer than 77) whose ids were computed with python3 running CLIP's
//    simple_tokenizer algorithm on the `regex` module (the engine CLIP uses) and the stdlib html.unescape,
//    without ftfy (a no-op on these texts). That script reproduces every published list above exactly.
//  - the vocabulary-layout test derives ids by hand from the merges file (id = 512 + merge line).
#include <catch2/catch.hpp>

#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "core/error.h"
#include "encoders/clip_bpe.h"
#include "helpers.h"

using ude2::encoders::ClipTokenizer;

namespace {

std::string vocab_path() {
  const std::string root = ude2::test::shared_data();
  return root.empty() ? std::string() : root + "/clip/bpe_simple_vocab_16e6.txt.gz";
}

const ClipTokenizer& clip() {
  static const ClipTokenizer tokenizer(vocab_path());
  return tokenizer;
}

struct Case {
  std::string text;
  std::vector<int64_t> ids;  // up to and including 49407; the rest of the 77 is 0
};

std::string repeat(const std::string& s, int n) {
  std::string out;
  for (int i = 0; i < n; ++i) out += s;
  return out;
}

const std::string kHfText =
    "This is a test\nI was born in 92000, and this is fals\303\251.\n\347\224\237\346\264\273\347\232\204\347\234"
    "\237\350\260\233\346\230\257\nHi  Hello\nHi   Hello\n\n \n  \n Hello\n<s>\nhi<s>there\nThe following string "
    "should be properly encoded: Hello.\nBut ird and \340\270\233\340\270\265   ird   \340\270\224\nHey how are "
    "you doing";

}  // namespace

TEST_CASE("[bpe] CLIP ids equal the published ones", "[bpe]") {
  if (!ude2::test::have_input(!vocab_path().empty(), "../shared/data")) return;
  // clang-format off: the published ids, 15 a row
  const std::vector<int64_t> hf = {49406, 589,   533,  320,   1628, 328,  739,  2683,  530,  280,   273,  271,  271,
                                   271,   267,   537,  589,   533,  2778, 82,   4166,  269,  33375, 162,  112,  119,
                                   163,   248,   226,  41570, 164,  108,  249,  42891, 363,  1883,  3306, 1883, 3306,
                                   3306,  283,   338,  285,   1883, 283,  338,  285,   997,  518,   3473, 9696, 1535,
                                   655,   12560, 524,  33703, 281,  3306, 269,  767,   2770, 537,   1777, 505,  20278,
                                   2770,  38825, 2189, 829,   631,  592,  1960, 49407};
  // clang-format on
  std::vector<int64_t> padded = hf;  // 73 ids, then zero padding to 77
  padded.resize(77, 0);
  CHECK(clip().tokenize(kHfText) == padded);
  std::vector<int64_t> with_emoji(hf.begin() + 1, hf.end() - 1);
  with_emoji.insert(with_emoji.begin() + 4, 3020);  // "\360\237\230\212" -> 'ðŁĺĬ</w>'
  std::string text = kHfText;
  text.insert(std::string("This is a test").size(), " \360\237\230\212");
  CHECK(clip().encode(text) == with_emoji);
  CHECK(clip().encode("a photo of a cat") == std::vector<int64_t>{320, 1125, 539, 320, 2368});
  CHECK(clip().encode("a photo of a dog") == std::vector<int64_t>{320, 1125, 539, 320, 1929});
}

TEST_CASE("[bpe] CLIP ids on 23 varied sentences", "[bpe]") {
  if (!ude2::test::have_input(!vocab_path().empty(), "../shared/data")) return;
  const std::string long_text = repeat("a person jumps up and down ", 14);
  // clang-format off: one sentence and its ids a row
  const std::vector<Case> cases = {
      {"a photo of a cat", {49406, 320, 1125, 539, 320, 2368, 49407}},
      {"a photo of a dog", {49406, 320, 1125, 539, 320, 1929, 49407}},
      {"a diagram", {49406, 320, 22697, 49407}},
      {"The quick brown fox jumps over the lazy dog.",
       {49406, 518, 3712, 2866, 3240, 18911, 962, 518, 10753, 1929, 269, 49407}},
      {"A person walks forward, turns around and sits down.",
       {49406, 320, 2533, 8192, 2342, 267, 3185, 1630, 537, 12726, 1136, 269, 49407}},
      {"a man kicks with his left leg twice", {49406, 320, 786, 6989, 593, 787, 1823, 4924, 6970, 49407}},
      {"Don't stop! It's 3:45pm, isn't it?",
       {49406, 847, 713, 1691, 256, 585, 568, 274, 281, 275, 276, 990, 267, 2923, 713, 585, 286, 49407}},
      {"She'll say they've gone; we'd know I'm sure you're right.",
       {49406, 1043, 1342, 1451, 889, 1200, 3601, 282, 649, 1896, 1038, 328, 880, 1650, 592, 982, 1155, 269, 49407}},
      {"a state-of-the-art, well-known T-pose -- then a half-turn",
       {49406, 320, 1295, 268,  539,  268,  518, 268,  794, 267,  1123, 268,
        3102,  339, 268,  4230, 2432, 1594, 320, 2349, 268, 2105, 49407}},
      {"1,234.56 people in 2024 ran 10km",
       {49406, 272, 267, 273, 274, 275, 269, 276, 277, 1047, 530, 273, 271, 273, 275, 4031, 272, 271, 4590, 49407}},
      {"rock &amp; roll &lt;3 &quot;quoted&quot; &#39;single&#39; &#x263A; &amp;amp;",
       {49406, 2172, 261, 3341, 283, 274, 257, 27706, 257, 568, 17005, 262, 8703, 261, 49407}},
      {"   lots   of\t\twhitespace\n\nand newlines   ", {49406, 2958, 539, 4699, 2138, 537, 1218, 3418, 49407}},
      {"UPPER CASE and MiXeD CaSe", {49406, 7067, 2068, 537, 6780, 2068, 49407}},
      {"Caf\303\251 na\303\257ve r\303\251sum\303\251 \342\200\224 \303\274ber Stra\303\237e",
       {49406, 15304, 1097, 35689, 563, 29106, 7054, 4166, 2005, 6522, 1516, 1894, 127, 253, 324, 49407}},
      {"\316\225\316\273\316\273\316\267\316\275\316\271\316\272\316\254 \316\243\316\237\316\246\316\231\316\221\316\243 and \320\240\321\203\321\201\321\201\320\272\320\270\320\271 \321\202\320\265\320\272\321\201\321\202",
       {49406, 138,   113,   138,   119,   138,   119, 138,   115,   138,   121,   138, 117, 138,  118,
        138,   361,   139,   225,   138,   123,   139, 228,   138,   117,   138,   109, 139, 480,  537,
        16370, 39729, 23669, 23669, 27152, 29503, 373, 17875, 22176, 27152, 23669, 141, 480, 49407}},
      {"\346\227\245\346\234\254\350\252\236\343\201\256\343\203\206\343\202\255\343\202\271\343\203\210 and \355\225\234\352\265\255\354\226\264",
       {49406, 39121, 44353, 34002, 252, 21575, 2429, 228, 47121, 32421, 486, 537, 15197, 250, 31871, 255, 31625, 368,
        49407}},
      {"emoji \360\237\216\211\360\237\216\211 party \360\237\225\272\360\237\222\203 time",
       {49406, 16327, 13450, 1580, 33958, 14333, 788, 49407}},
      {"A\n'll 11p223RF\342\230\206ho!!to?'d'd''d of a cat to-$''d.",
       {49406, 320,  1342, 272, 272, 335, 273,  273, 274, 16368, 13439, 2971, 748, 531,  13610,
        323,   1896, 8445, 323, 539, 320, 2368, 531, 12,  3,     8445,  323,  269, 49407}},
      {"<|startoftext|>hello<|endoftext|> world", {49406, 49406, 3306, 49407, 1002, 49407}},
      {"!!!???...,,, ;-) :-( <3", {49406, 11194, 40017, 3002, 14811, 10475, 25137, 283, 274, 49407}},
      {"x\302\262 + y\302\262 = \302\275 and \331\243\331\244 apples",
       {49406, 343, 41175, 266, 344, 41175, 284, 33613, 537, 149, 352, 149, 353, 14032, 49407}},
      {long_text,
       {49406, 320,   2533, 18911, 705,  537,   1136, 320,   2533, 18911, 705,  537,   1136, 320,   2533, 18911,
        705,   537,   1136, 320,   2533, 18911, 705,  537,   1136, 320,   2533, 18911, 705,  537,   1136, 320,
        2533,  18911, 705,  537,   1136, 320,   2533, 18911, 705,  537,   1136, 320,   2533, 18911, 705,  537,
        1136,  320,   2533, 18911, 705,  537,   1136, 320,   2533, 18911, 705,  537,   1136, 320,   2533, 18911,
        705,   537,   1136, 320,   2533, 18911, 705,  537,   1136, 320,   2533, 18911, 49407}},
      {"", {49406, 49407}},
  };
  // clang-format on
  REQUIRE(cases.size() == 23);
  for (const auto& c : cases) {
    INFO("text: " << c.text);
    std::vector<int64_t> expected = c.ids;
    expected.resize(77, 0);
    CHECK(clip().tokenize(c.text) == expected);
  }
  // Truncation keeps the end of text as the last of the 77 ids.
  const auto cut = clip().tokenize(long_text);
  CHECK(cut.size() == 77);
  CHECK(cut.back() == ClipTokenizer::kEndOfText);
  CHECK(clip().tokenize(long_text, 10) ==
        std::vector<int64_t>{49406, 320, 2533, 18911, 705, 537, 1136, 320, 2533, 49407});
  // A batch is the same ids as a tensor.
  const auto batch = clip().tokenize_batch({"a photo of a cat", ""});
  REQUIRE(batch.sizes() == torch::IntArrayRef({2, 77}));
  CHECK(batch[0][5].item<int64_t>() == 2368);
  CHECK(batch[1][1].item<int64_t>() == 49407);
  CHECK(batch[1][2].item<int64_t>() == 0);
}

TEST_CASE("[bpe] vocabulary layout derived by hand from the merges file", "[bpe]") {
  if (!ude2::test::have_input(!vocab_path().empty(), "../shared/data")) return;
  const std::string text = ude2::encoders::read_gzip(vocab_path());
  std::vector<std::string> lines;
  std::stringstream ss(text);
  for (std::string line; std::getline(ss, line);) lines.push_back(line);
  REQUIRE(lines.size() >= 48895);
  // Merge line k (1-based after the header) creates token id 511 + k.
  auto merged = [&](int64_t id) {
    std::string l = lines[static_cast<size_t>(id - 511)];
    l.erase(l.find(' '), 1);
    return l;
  };
  CHECK(merged(1125) == "photo</w>");
  CHECK(merged(2368) == "cat</w>");
  CHECK(merged(22697) == "diagram</w>");
  CHECK(clip().token(1125) == "photo</w>");
  CHECK(clip().token(0) == "!");  // bytes_to_unicode order starts at '!'
  CHECK(clip().token(256) == "!</w>");
  CHECK(clip().token(320) == "a</w>");  // 'a' is the 65th printable byte: 256 + 64
  CHECK(clip().token(49406) == "<|startoftext|>");
  CHECK(clip().token(49407) == "<|endoftext|>");
  // Single words that are whole vocabulary entries come out as that one id.
  CHECK(clip().encode("photo") == std::vector<int64_t>{1125});
  CHECK(clip().encode("diagram") == std::vector<int64_t>{22697});
  CHECK(ude2::test::error_of([] { clip().token(49408); }) == "CLIP token id 49408 is out of range 0..49407");
  CHECK(clip().decode(clip().tokenize("A Photo of a CAT!")) == "a photo of a cat !");
  CHECK(clip().decode(clip().tokenize("caf\303\251 \360\237\230\212")) == "caf\303\251 \360\237\230\212");
}

TEST_CASE("[bpe] clean-up and pre-tokenizer", "[bpe]") {
  using ude2::encoders::clip_clean;
  using ude2::encoders::clip_pre_tokenize;
  CHECK(clip_clean("  A&amp;B\t\t C \n") == "a&b c");
  CHECK(clip_clean("&amp;lt;x&gt") == "<x>");                  // unescaped twice; legacy entity without ';'
  CHECK(clip_clean("&#65;&#x42;&#128;") == "ab\342\202\254");  // numeric refs; C1 128 is the euro sign
  CHECK(clip_clean("&bogus; &") == "&bogus; &");
  CHECK(clip_clean("\303\204\303\226\303\234 \316\243\316\237\316\246\316\231\316\221\316\243") ==
        "\303\244\303\266\303\274 \317\203\316\277\317\206\316\271\316\261\317\202");  // final sigma
  CHECK(clip_clean("a\302\240\342\200\203b") == "a b");                                // NBSP and em space are \s
  CHECK(clip_pre_tokenize("don't stop!! it's") == std::vector<std::string>{"don", "'t", "stop", "!!", "it", "'s"});
  CHECK(clip_pre_tokenize("?'d''d 2024") == std::vector<std::string>{"?'", "d", "''", "d", "2", "0", "2", "4"});
  CHECK(clip_pre_tokenize("x<|endoftext|>") == std::vector<std::string>{"x", "<|endoftext|>"});
  CHECK(clip_pre_tokenize("!<|endoftext|>") == std::vector<std::string>{"!<|", "endoftext", "|>"});
  // Thai: a letter then a combining vowel (a mark, neither \p{L} nor \p{N}).
  CHECK(clip_pre_tokenize("\340\270\233\340\270\265") == std::vector<std::string>{"\340\270\233", "\340\270\265"});
  CHECK(clip_pre_tokenize("x\302\262") == std::vector<std::string>{"x", "\302\262"});  // superscript two is \p{N}
}

TEST_CASE("[bpe] bad vocabulary files", "[bpe]") {
  ude2::test::TempDir dir("bpe");
  const std::string plain = dir.write("plain.txt", "i n\nt h\n");
  CHECK_THAT(ude2::test::error_of([&] { ClipTokenizer t(plain); }),
             Catch::Contains("plain.txt") && Catch::Contains("not a gzip file"));
  // A gzip header with a corrupt deflate body.
  std::string bad("\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\x03", 10);
  bad += std::string("\xff\xff\xff\xff\xff\xff\xff\xff\x00\x00\x00\x00\x10\x00\x00\x00", 16);
  const std::string corrupt = dir.write("corrupt.gz", bad);
  CHECK_THAT(ude2::test::error_of([&] { ude2::encoders::read_gzip(corrupt); }),
             Catch::Contains("corrupt.gz") && Catch::Contains("corrupt gzip data"));
  CHECK_THAT(ude2::test::error_of([&] { ClipTokenizer t(dir.file("missing.gz")); }), Catch::Contains("missing.gz"));
}

TEST_CASE("[bpe] ude2-data tokenize prints the 77 ids of each text", "[bpe]") {
  using ude2::test::program;
  using ude2::test::run_command;
  if (!ude2::test::have_input(!vocab_path().empty(), "../shared/data")) return;
  ude2::test::TempDir dir("tokenize");
  const std::string texts = dir.write("texts.txt", "a photo of a cat\na diagram\n");
  const auto r = run_command(program("ude2-data") + " tokenize --tokenizer clip --vocab " + vocab_path() + " --file " +
                             texts + " 'a photo of a dog'");
  REQUIRE(r.status == 0);
  std::stringstream lines(r.output);
  std::vector<std::vector<int64_t>> rows;
  for (std::string line; std::getline(lines, line);) {
    std::stringstream fields(line);
    std::vector<int64_t> ids;
    for (int64_t id; fields >> id;) ids.push_back(id);
    rows.push_back(ids);
  }
  REQUIRE(rows.size() == 3);  // the command-line text first, then the file's lines
  for (const auto& row : rows) CHECK(row.size() == 77);
  CHECK(std::vector<int64_t>(rows[0].begin(), rows[0].begin() + 8) ==
        std::vector<int64_t>{49406, 320, 1125, 539, 320, 1929, 49407, 0});
  CHECK(std::vector<int64_t>(rows[1].begin(), rows[1].begin() + 7) ==
        std::vector<int64_t>{49406, 320, 1125, 539, 320, 2368, 49407});
  CHECK(std::vector<int64_t>(rows[2].begin(), rows[2].begin() + 4) == std::vector<int64_t>{49406, 320, 22697, 49407});

  const auto missing = run_command(program("ude2-data") + " tokenize --vocab " + dir.file("none.gz") + " hello");
  CHECK(missing.status == 2);
  CHECK_THAT(missing.output, Catch::Contains("none.gz"));
  const auto nothing = run_command(program("ude2-data") + " tokenize --vocab " + vocab_path());
  CHECK(nothing.status == 2);
  CHECK_THAT(nothing.output, Catch::Contains("give texts on the command line or --file FILE"));
}
