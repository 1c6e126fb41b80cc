#include <catch2/catch.hpp>
#include <functional>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "helpers.h"
#include "io/pickle.h"

using namespace ude2;
using ude2::test::error_of;
using Catch::Matchers::Contains;

namespace {

// Pickle bytes spelled out opcode by opcode (names as in CPython's pickletools).
std::string op(std::initializer_list<int> v) {
  std::string s;
  for (int c : v) s += static_cast<char>(c);
  return s;
}
std::string u32(uint32_t n) { return op({int(n & 0xFF), int((n >> 8) & 0xFF), int((n >> 16) & 0xFF), int(n >> 24)}); }
std::string u64(uint64_t n) { return u32(static_cast<uint32_t>(n)) + u32(static_cast<uint32_t>(n >> 32)); }
std::string short_binunicode(const std::string& s) { return op({0x8c, int(s.size())}) + s; }
std::string binunicode(const std::string& s) { return "X" + u32(static_cast<uint32_t>(s.size())) + s; }
std::string binunicode8(const std::string& s) { return op({0x8d}) + u64(s.size()) + s; }
std::string short_binbytes(const std::string& s) { return op({'C', int(s.size())}) + s; }
std::string binbytes(const std::string& s) { return "B" + u32(static_cast<uint32_t>(s.size())) + s; }
std::string binint1(int v) { return op({'K', v}); }
const std::string kMark = "(", kTuple = "t", kTuple1 = op({0x85}), kTuple2 = op({0x86}), kTuple3 = op({0x87});
const std::string kNewTrue = op({0x88}), kNewFalse = op({0x89}), kNone = "N", kMemoize = op({0x94});
const std::string kStackGlobal = op({0x93}), kReduce = "R", kBuild = "b", kStop = ".", kSetItems = "u";
const std::string kEmptyDict = "}", kEmptyList = "]", kAppends = "e", kSetItem = "s", kAppend = "a";

// A numpy array as pickle.dump (protocol 4) writes it:
// _reconstruct(ndarray, (0,), b'b') BUILD (1, shape, dtype(name) BUILD (3, order, ...), fortran, raw bytes).
std::string ndarray(const std::string& multiarray, const std::vector<int>& shape, const std::string& dtype_name,
                    const std::string& order, bool fortran, const std::string& raw) {
  std::string p = short_binunicode(multiarray) + short_binunicode("_reconstruct") + kStackGlobal;
  p += short_binunicode("numpy") + short_binunicode("ndarray") + kStackGlobal;
  p += binint1(0) + kTuple1 + short_binbytes("b") + kTuple3 + kReduce;
  p += kMark + binint1(1) + kMark;
  for (int d : shape) p += binint1(d);
  p += kTuple;
  p += short_binunicode("numpy") + short_binunicode("dtype") + kStackGlobal + short_binunicode(dtype_name) + kNewFalse +
       kNewTrue + kTuple3 + kReduce;
  p += kMark + binint1(3) + short_binunicode(order) + kNone + kNone + kNone + "J" + u32(0xFFFFFFFF) + "J" +
       u32(0xFFFFFFFF) + binint1(0) + kTuple + kBuild;
  p += (fortran ? kNewTrue : kNewFalse) + binbytes(raw) + kTuple + kBuild;
  return p;
}

template <typename T>
std::string raw_le(std::initializer_list<T> values) {
  std::string s;
  for (T v : values) s.append(reinterpret_cast<const char*>(&v), sizeof v);
  return s;
}

}  // namespace

TEST_CASE("pickle: plain data through the protocol 2 opcodes", "[pickle]") {
  // {'ints': [7, 256, -2, 2**32, -1, -32768], 'f': 1.5, 'none': None, 'flags': (True, False),
  //  't3': (1, 2, 3), 't0': (), 'b': b'abc', 'a': L, 'c': L} where L = [9] is one list stored in the memo.
  std::string p = op({0x80, 2}) + kEmptyDict + op({'q', 0}) + kMark;
  p += binunicode("ints") + kEmptyList + kMark + binint1(7) + op({'M', 0x00, 0x01}) + "J" + u32(0xFFFFFFFE);
  p += op({0x8a, 5, 0, 0, 0, 0, 1});            // LONG1 2**32
  p += op({0x8a, 1, 0xFF});                     // LONG1 -1
  p += op({0x8b}) + u32(2) + op({0x00, 0x80});  // LONG4 -32768
  p += kAppends;
  p += binunicode("f") + op({'G', 0x3F, 0xF8, 0, 0, 0, 0, 0, 0});
  p += binunicode("none") + kNone;
  p += binunicode("flags") + kNewTrue + kNewFalse + kTuple2;
  p += binunicode("t3") + binint1(1) + binint1(2) + binint1(3) + kTuple3;
  p += binunicode("t0") + ")";
  p += binunicode("b") + short_binbytes("abc");
  p += kSetItems;
  p += binunicode("a") + kEmptyList + op({'q', 1}) + kSetItem;                // d['a'] = L (memo 1)
  p += binunicode("c") + op({'h', 1}) + kSetItem;                             // d['c'] = the same L
  p += op({'h', 1}) + binint1(9) + kAppend + "0";                             // L.append(9); POP
  p += binunicode("f") + op({'G', 0x40, 0x04, 0, 0, 0, 0, 0, 0}) + kSetItem;  // d['f'] = 2.5 replaces 1.5
  p += kStop;

  const auto v = io::parse_pickle(p, "plain.pkl");
  REQUIRE(v.kind() == io::PickleValue::Kind::dict);
  CHECK(v.keys() == std::vector<std::string>{"ints", "f", "none", "flags", "t3", "t0", "b", "a", "c"});
  const auto& ints = v.find("ints")->as_items();
  REQUIRE(ints.size() == 6);
  CHECK(ints[0].as_int() == 7);
  CHECK(ints[1].as_int() == 256);
  CHECK(ints[2].as_int() == -2);
  CHECK(ints[3].as_int() == 4294967296LL);
  CHECK(ints[4].as_int() == -1);
  CHECK(ints[5].as_int() == -32768);
  CHECK(v.find("f")->as_double() == 2.5);
  CHECK(v.find("none")->kind() == io::PickleValue::Kind::none);
  const auto& flags = v.find("flags")->as_items();
  CHECK(v.find("flags")->kind() == io::PickleValue::Kind::tuple);
  CHECK(flags[0].as_bool());
  CHECK(!flags[1].as_bool());
  CHECK(v.find("t3")->as_items()[2].as_int() == 3);
  CHECK(v.find("t0")->as_items().empty());
  CHECK(v.find("b")->as_bytes() == "abc");
  // The list was filled after both keys referred to it: both see [9].
  REQUIRE(v.find("a")->as_items().size() == 1);
  CHECK(v.find("a")->as_items()[0].as_int() == 9);
  CHECK(v.find("c")->as_items()[0].as_int() == 9);
  CHECK(v.find("missing") == nullptr);
  CHECK_THAT(error_of([&] { v.find("b")->as_tensor("plain.pkl: b"); }),
             Contains("plain.pkl: b: expected a numeric ndarray, found bytes"));
  CHECK_THAT(error_of([&] { io::require(v, "smpl_poses", "plain.pkl"); }),
             Contains("plain.pkl: no key 'smpl_poses'") && Contains("keys present: ints, f, none"));
}

TEST_CASE("pickle: protocol 4/5 opcodes (FRAME, MEMOIZE, unicode and bytes widths, sets)", "[pickle]") {
  std::string body = kEmptyDict + kMemoize + kMark;
  body += short_binunicode("long") + binunicode8("w\xC3\xB6rd");  // UTF-8 stays UTF-8
  body += short_binunicode("b8") + op({0x8e}) + u64(2) + "hi";
  body += short_binunicode("ba") + op({0x96}) + u64(1) + "z";  // BYTEARRAY8
  body += short_binunicode("set") + op({0x8f}) + kMemoize + kMark + binint1(4) + binint1(5) + op({0x90});
  body += short_binunicode("frozen") + kMark + binint1(6) + op({0x91});
  body += short_binunicode("again") + op({'h', 1});  // memo 0 is the dict, memo 1 the set
  body += kSetItems + kStop;
  const std::string p = op({0x80, 5, 0x95}) + u64(body.size()) + body;
  const auto v = io::parse_pickle(p, "p5.pkl");
  CHECK(v.find("long")->as_string() == "w\xC3\xB6rd");
  CHECK(v.find("b8")->as_bytes() == "hi");
  CHECK(v.find("ba")->as_bytes() == "z");
  REQUIRE(v.find("set")->as_items().size() == 2);
  CHECK(v.find("set")->as_items()[1].as_int() == 5);
  CHECK(v.find("frozen")->as_items()[0].as_int() == 6);
  CHECK(v.find("again")->as_items().size() == 2);

  CHECK_THAT(error_of([] {
               io::parse_pickle(op({0x80, 6}) + kNone + kStop, "p6.pkl");
             }),
             Contains("p6.pkl: byte 0: unsupported pickle protocol 6"));
}

TEST_CASE("pickle: numpy arrays, numpy 1 and numpy 2 names, byte orders, Fortran, scalars, text", "[pickle]") {
  // {'a': float32 [[1, 2, 3], [4, 5, 6]], 'f': big-endian int16 Fortran [[1, 2], [3, 4]],
  //  's': np.float64(0.25), 'u': '<U3' ['ab', 'xyz'], 'z': uint16 [65535]}
  std::string p = op({0x80, 4}) + kEmptyDict + kMark;
  p += short_binunicode("a") +
       ndarray("numpy.core.multiarray", {2, 3}, "f4", "<", false, raw_le<float>({1, 2, 3, 4, 5, 6}));
  // Column-major 1, 3, 2, 4, each big-endian.
  p += short_binunicode("f") + ndarray("numpy._core.multiarray", {2, 2}, "i2", ">", true, op({0, 1, 0, 3, 0, 2, 0, 4}));
  p += short_binunicode("s") + short_binunicode("numpy.core.multiarray") + short_binunicode("scalar") + kStackGlobal +
       short_binunicode("numpy") + short_binunicode("dtype") + kStackGlobal + short_binunicode("f8") + kNewFalse +
       kNewTrue + kTuple3 + kReduce + kMark + binint1(3) + short_binunicode("<") + kNone + kNone + kNone + "J" +
       u32(0xFFFFFFFF) + "J" + u32(0xFFFFFFFF) + binint1(0) + kTuple + kBuild + short_binbytes(raw_le<double>({0.25})) +
       kTuple2 + kReduce;
  std::string u3;
  for (char c : std::string("ab\0xyz", 6)) u3 += std::string(1, c) + std::string(3, '\0');
  p += short_binunicode("u") + ndarray("numpy.core.multiarray", {2}, "U3", "<", false, u3);
  p += short_binunicode("z") + ndarray("numpy.core.multiarray", {1}, "u2", "<", false, op({0xFF, 0xFF}));
  p += kSetItems + kStop;

  const auto v = io::parse_pickle(p, "np.pkl");
  const auto& a = v.find("a")->as_tensor();
  CHECK(a.scalar_type() == torch::kFloat);
  CHECK(a.equal(torch::tensor({{1.f, 2.f, 3.f}, {4.f, 5.f, 6.f}})));
  const auto& f = v.find("f")->as_tensor();
  CHECK(f.scalar_type() == torch::kInt16);
  CHECK(f.is_contiguous());
  CHECK(f.equal(torch::tensor({{1, 2}, {3, 4}}, torch::kInt16)));
  CHECK(v.find("s")->as_tensor().dim() == 0);
  CHECK(v.find("s")->as_double() == 0.25);
  const auto& u = v.find("u")->as_items();
  REQUIRE(u.size() == 2);
  CHECK(u[0].as_string() == "ab");
  CHECK(u[1].as_string() == "xyz");
  CHECK(v.find("z")->as_tensor()[0].item<int>() == 65535);

  // An object array's state holds a list of objects, not bytes: refused.
  std::string obj = op({0x80, 4}) + ndarray("numpy.core.multiarray", {1}, "O8", "|", false, "");
  const auto at = obj.rfind("B");
  obj = obj.substr(0, at) + kEmptyList + kTuple + kBuild + kStop;
  CHECK_THAT(error_of([&] { io::parse_pickle(obj, "obj.pkl"); }), Contains("obj.pkl: byte") && Contains("object"));
  // Wrong data size for the shape.
  const std::string short_data = op({0x80, 4}) +
                                 ndarray("numpy.core.multiarray", {4}, "f8", "<", false, std::string(16, '\0')) + kStop;
  CHECK_THAT(error_of([&] { io::parse_pickle(short_data, "short.pkl"); }),
             Contains("short.pkl: byte") && Contains("needs 32 bytes, found 16"));
}

TEST_CASE("pickle: a hostile pickle is refused by name and nothing runs", "[pickle]") {
  test::TempDir dir("pickle-hostile");
  const std::string marker = dir.file("pwned");
  // Protocol 2: GLOBAL 'os\nsystem\n', the command string, TUPLE1, REDUCE, STOP = os.system("touch ...").
  const std::string evil = op({0x80, 2}) + "cos\nsystem\n" + binunicode("touch " + marker) + kTuple1 + kReduce + kStop;
  const auto path = dir.file("evil.pkl");
  fs::write_file_atomic(path, evil);
  const auto msg = error_of([&] { io::read_pickle(path); });
  CHECK_THAT(msg, Contains(path + ": byte 2: refusing global 'os.system'") && Contains("nothing in a pickle is run"));
  CHECK(!fs::exists(marker));

  // The same through STACK_GLOBAL (protocol 4), and other classics.
  const std::string eval = op({0x80, 4}) + short_binunicode("builtins") + short_binunicode("eval") + kStackGlobal +
                           short_binunicode("__import__('os').system('touch " + marker + "')") + kTuple1 + kReduce +
                           kStop;
  CHECK_THAT(error_of([&] { io::parse_pickle(eval, "eval.pkl"); }),
             Contains("eval.pkl: byte ") && Contains("refusing global 'builtins.eval'"));
  const std::string popen = op({0x80, 2}) + "csubprocess\nPopen\n" + kStop;
  CHECK_THAT(error_of([&] { io::parse_pickle(popen, "popen.pkl"); }), Contains("refusing global 'subprocess.Popen'"));
  // A lookalike module path is not numpy.
  const std::string fake = op({0x80, 2}) + "cnumpy.core.multiarray.os\nsystem\n" + kStop;
  CHECK_THAT(error_of([&] { io::parse_pickle(fake, "fake.pkl"); }), Contains("refusing global"));
  // Object creation and persistent ids are refused too.
  CHECK_THAT(error_of([] {
               io::parse_pickle(op({0x80, 2}) + kNone + kEmptyList + op({0x81}) + kStop, "n.pkl");
             }),
             Contains("n.pkl: byte 4: refusing NEWOBJ"));
  CHECK_THAT(error_of([] {
               io::parse_pickle(op({0x80, 2}) + kNone + "Q" + kStop, "t.pkl");
             }),
             Contains("persistent ids"));
  CHECK(!fs::exists(marker));
}

TEST_CASE("pickle: corrupt and truncated pickles name the file and the byte offset", "[pickle]") {
  CHECK_THAT(error_of([] {
               io::parse_pickle(op({0x80, 2, 0xFF}), "u.pkl");
             }),
             Contains("u.pkl: byte 2: corrupt pickle: unknown opcode 0xff"));
  CHECK_THAT(error_of([] {
               io::parse_pickle(op({0x80, 2}) + kNone, "nostop.pkl");
             }),
             Contains("nostop.pkl: byte 3: truncated pickle: the data ends before STOP"));
  CHECK_THAT(error_of([] {
               io::parse_pickle(op({0x80, 2}) + binbytes("abcdef").substr(0, 7), "tb.pkl");
             }),
             Contains("tb.pkl: byte 2: truncated pickle: opcode BINBYTES needs 6 more bytes at byte 7, only 2 left"));
  CHECK_THAT(error_of([] {
               io::parse_pickle(op({0x80, 2}) + kTuple2 + kStop, "under.pkl");
             }),
             Contains("under.pkl: byte 2: corrupt pickle: stack underflow (opcode TUPLE2)"));
  CHECK_THAT(error_of([] {
               io::parse_pickle(op({0x80, 2}) + kAppends + kStop, "mark.pkl");
             }),
             Contains("mark.pkl: byte 2: corrupt pickle: no MARK"));
  CHECK_THAT(error_of([] {
               io::parse_pickle(op({0x80, 2, 'h', 7}) + kStop, "memo.pkl");
             }),
             Contains("memo.pkl: byte 2: corrupt pickle: memo entry 7 was never stored"));
  CHECK_THAT(error_of([] {
               io::parse_pickle(op({0x80, 2}) + kNone + binint1(1) + kAppend + kStop, "app.pkl");
             }),
             Contains("app.pkl: byte 5: corrupt pickle: cannot append to a None"));
  CHECK_THAT(error_of([] {
               io::parse_pickle(op({0x80, 2}) + "cos\nsys", "line.pkl");
             }),
             Contains("line.pkl: byte 2: truncated pickle: opcode GLOBAL has no terminating newline"));
  test::TempDir dir("pickle-empty");
  CHECK_THAT(error_of([&] { io::read_pickle(dir.write("empty.pkl", "")); }), Contains("empty.pkl: byte 0: truncated"));
  CHECK_THAT(error_of([&] { io::read_pickle(dir.file("none.pkl")); }), Contains("none.pkl: no such file"));
}

TEST_CASE("pickle: the AIST++ sample holds the poses and translations decoded by hand", "[pickle]") {
  const auto root = test::shared_data();
  if (!ude2::test::have_input(!root.empty(), "../shared/data")) return;
  const auto path = root + "/aistpp/sample.pkl";
  const auto v = io::read_pickle(path);
  // Protocol 4, a dict of two float arrays (this sample has no smpl_scaling, unlike full AIST++ files).
  CHECK(v.keys() == std::vector<std::string>{"smpl_poses", "smpl_trans"});
  const auto& poses = io::require(v, "smpl_poses", path).as_tensor(path + ": smpl_poses");
  CHECK(poses.scalar_type() == torch::kDouble);
  REQUIRE(poses.sizes() == torch::IntArrayRef({127, 72}));
  // Element values read from the BINBYTES payload at byte 163 (little-endian float64) with pickletools.
  CHECK(poses[0][0].item<double>() == 0.06838633653324534);
  CHECK(poses[0][1].item<double>() == -0.4498303468281091);
  CHECK(poses[0][3].item<double>() == -0.6283184867333184);
  CHECK(poses[1][0].item<double>() == 0.05201858977843848);
  CHECK(poses[10][5].item<double>() == 0.3462589331387692);
  CHECK(poses[126][71].item<double>() == 0.007641701064392668);
  const auto& trans = io::require(v, "smpl_trans", path).as_tensor(path + ": smpl_trans");
  CHECK(trans.scalar_type() == torch::kFloat);
  REQUIRE(trans.sizes() == torch::IntArrayRef({127, 3}));
  CHECK(trans[0][0].item<float>() == static_cast<float>(-0.24930426478385925));
  CHECK(trans[0][1].item<float>() == static_cast<float>(1.857776403427124));
  CHECK(trans[50][1].item<float>() == static_cast<float>(1.931917428970337));
  CHECK(trans[126][2].item<float>() == static_cast<float>(-0.29358330368995667));
  CHECK_THAT(error_of([&] { io::require(v, "smpl_scaling", path); }),
             Contains(path + ": no key 'smpl_scaling'") && Contains("keys present: smpl_poses, smpl_trans"));

  // Cut anywhere, it fails with the offset instead of returning garbage.
  const std::string bytes = fs::read_file(path);
  CHECK_THAT(error_of([&] { io::parse_pickle(bytes.substr(0, 1000), path); }),
             Contains(path + ": byte 158: truncated pickle: opcode BINBYTES needs 73152 more bytes"));
  CHECK_THAT(error_of([&] { io::parse_pickle(bytes.substr(0, bytes.size() - 1), path); }),
             Contains(path + ": byte 73315: truncated pickle: frame of 1612 bytes, only 1611 left"));
  // Every cut is a UserError with an offset, never a crash or another exception type.
  int cuts = 0, user_errors = 0;
  for (size_t cut = 0; cut < bytes.size(); cut += cut < 400 ? 1 : 211) {
    ++cuts;
    if (error_of([&] { io::parse_pickle(bytes.substr(0, cut), path); }).find(path + ": byte ") == 0) ++user_errors;
  }
  CHECK(user_errors == cuts);
  CHECK_THAT(error_of([&] { io::parse_pickle(bytes.substr(0, 12), path); }),
             Contains(path + ": byte 2: truncated pickle: frame of 147 bytes, only 1 left"));
}

TEST_CASE("a pickle nested 200,000 deep or expanding through shared objects is an error, not a crash",
          "[pickle][errors]") {
  // 200,000 nested empty lists (Python's own unpickler loads it): this crashed with a stack overflow.
  std::string deep = "\x80\x02";
  deep += std::string(200000, ']') + std::string(199999, 'a') + ".";
  CHECK(test::error_of([&] { io::parse_pickle(deep, "deep.pkl"); }) ==
        "deep.pkl: byte 400001: pickle nests deeper than 500 levels (a self-referencing object?)");
  // x = []; 30 times x = [x, x]: 304 bytes that become 2^31 values when every use is copied.
  std::string shared = "\x80\x02]";
  for (int i = 0; i < 30; ++i) shared += std::string("q\x00", 2) + "0](" + std::string("h\x00h\x00", 4) + "e";
  shared += ".";
  CHECK_THAT(test::error_of([&] { io::parse_pickle(shared, "shared.pkl"); }),
             Contains("shared.pkl: byte 303: pickle expands to more than 1019456 values"));
  // Three levels of the same sharing are 15 values, and fine.
  std::string small = "\x80\x02]";
  for (int i = 0; i < 3; ++i) small += std::string("q\x00", 2) + "0](" + std::string("h\x00h\x00", 4) + "e";
  small += ".";
  const auto v = io::parse_pickle(small, "small.pkl");
  REQUIRE(v.as_items().size() == 2);
  CHECK(v.as_items()[0].as_items()[1].as_items().size() == 2);
}

namespace {
io::PickleValue sample_value() {
  io::PickleDict inner;
  inner.items.emplace_back(io::PickleValue{std::string("body")},
                           io::PickleValue{torch::arange(12, torch::kFloat).view({1, 3, 4}) * 0.5});
  inner.items.emplace_back(io::PickleValue{std::string("ids")}, io::PickleValue{torch::tensor({3, -2}, torch::kLong)});
  io::PickleList list;
  list.items = {io::PickleValue{int64_t{1}}, io::PickleValue{std::string("a")}, io::PickleValue{}};
  io::PickleDict d;
  d.items.emplace_back(io::PickleValue{std::string("pred")}, io::PickleValue{std::move(inner)});
  d.items.emplace_back(io::PickleValue{std::string("caption")}, io::PickleValue{std::string("2_scott_0_1_1")});
  d.items.emplace_back(io::PickleValue{std::string("n")}, io::PickleValue{int64_t{1} << 40});
  d.items.emplace_back(io::PickleValue{std::string("f")}, io::PickleValue{-1.25});
  d.items.emplace_back(io::PickleValue{std::string("flag")}, io::PickleValue{true});
  d.items.emplace_back(io::PickleValue{std::string("list")}, io::PickleValue{std::move(list)});
  return io::PickleValue{std::move(d)};
}
}  // namespace

TEST_CASE("pickle writer: what it writes reads back, in ude2 and in numpy (an object .npy as np.save writes)",
          "[pickle]") {
  const auto value = sample_value();
  const auto back = io::parse_pickle(io::encode_pickle(value), "written.pkl");
  CHECK(back.find("caption")->as_string() == "2_scott_0_1_1");
  CHECK(back.find("n")->as_int() == (int64_t{1} << 40));
  CHECK(back.find("f")->as_double() == -1.25);
  CHECK(back.find("flag")->as_bool());
  CHECK(back.find("list")->as_items().size() == 3);
  CHECK(torch::equal(back.find("pred")->find("body")->as_tensor(),
                     torch::arange(12, torch::kFloat).view({1, 3, 4}) * 0.5));
  CHECK(torch::equal(back.find("pred")->find("ids")->as_tensor(), torch::tensor({3, -2}, torch::kLong)));

  if (!test::have_input(test::run_command("/usr/bin/python3 -c 'import numpy'").status == 0, "Python's numpy")) return;
  test::TempDir dir("pickle-writer");
  const std::string path = dir.file("demo.npy");
  io::write_npy_object(path, value);
  const auto r = test::run_command(
      "/usr/bin/python3 -c \"import numpy as np; d = np.load('" + path +
      "', allow_pickle=True).item(); b = d['pred']['body']; print(type(d).__name__, b.dtype, b.shape, float(b.sum()), "
      "d['pred']['ids'].tolist(), d['caption'], d['n'], d['f'], d['flag'], d['list'])\"");
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK_THAT(r.output,
             Contains("dict float32 (1, 3, 4) 33.0 [3, -2] 2_scott_0_1_1 1099511627776 -1.25 True [1, 'a', None]"));
  CHECK_THAT(test::error_of([] { io::encode_pickle(io::PickleValue{torch::zeros({2}, torch::kHalf)}); }),
             Contains("a tensor of Half has no numpy form here"));
}
