#include <unistd.h>
#include <zip.h>

#include <catch2/catch.hpp>
#include <cstring>
#include <filesystem>
#include <functional>
#include <torch/torch.h>

#include "core/error.h"
#include "core/fs.h"
#include "helpers.h"
#include "io/npy.h"

using namespace ude2;
using ude2::test::error_of;
using Catch::Matchers::Contains;

namespace {

std::string bytes(std::initializer_list<int> v) {
  std::string s;
  for (int c : v) s += static_cast<char>(c);
  return s;
}

// A .npy file built by hand, as numpy lays it out: magic, version, header length, dict, data.
std::string npy(const std::string& descr, bool fortran, const std::string& shape, const std::string& data,
                int major = 1) {
  std::string dict = "{'descr': '" + descr + "', 'fortran_order': " + (fortran ? "True" : "False") +
                     ", 'shape': " + shape + ", }";
  const size_t prefix = major == 1 ? 10 : 12;
  while ((prefix + dict.size() + 1) % 64 != 0) dict += ' ';
  dict += '\n';
  std::string out = "\x93NUMPY";
  out += static_cast<char>(major);
  out += '\0';
  const auto n = static_cast<uint32_t>(dict.size());
  out += static_cast<char>(n & 0xFF);
  out += static_cast<char>((n >> 8) & 0xFF);
  if (major > 1) out += std::string(2, '\0');
  return out + dict + data;
}

template <typename T>
std::string le(std::initializer_list<T> values) {
  std::string s;
  for (T v : values) s.append(reinterpret_cast<const char*>(&v), sizeof v);  // the test host is little-endian
  return s;
}

}  // namespace

TEST_CASE("npy: every integer dtype, both byte orders, with the documented torch types", "[npy]") {
  auto i2 = io::decode_npy(npy("<i2", false, "(3,)", le<int16_t>({1, -2, 300})), "t").tensor;
  CHECK(i2.scalar_type() == torch::kInt16);
  CHECK(i2[0].item<int>() == 1);
  CHECK(i2[1].item<int>() == -2);
  CHECK(i2[2].item<int>() == 300);

  // Big-endian int32 1 and -2.
  auto be = io::decode_npy(npy(">i4", false, "(2,)", bytes({0, 0, 0, 1, 0xFF, 0xFF, 0xFF, 0xFE})), "t").tensor;
  CHECK(be.scalar_type() == torch::kInt32);
  CHECK(be[0].item<int>() == 1);
  CHECK(be[1].item<int>() == -2);

  auto i8 = io::decode_npy(npy("<i8", false, "(1,)", le<int64_t>({-5000000000LL})), "t").tensor;
  CHECK(i8.scalar_type() == torch::kInt64);
  CHECK(i8[0].item<int64_t>() == -5000000000LL);

  auto s1 = io::decode_npy(npy("|i1", false, "(2,)", bytes({0x80, 0x7F})), "t").tensor;
  CHECK(s1.scalar_type() == torch::kInt8);
  CHECK(s1[0].item<int>() == -128);
  CHECK(s1[1].item<int>() == 127);

  auto u1 = io::decode_npy(npy("|u1", false, "(2,)", bytes({0xFF, 0x01})), "t").tensor;
  CHECK(u1.scalar_type() == torch::kUInt8);
  CHECK(u1[0].item<int>() == 255);

  // Unsigned types torch lacks widen without changing the value.
  auto u2 = io::decode_npy(npy("<u2", false, "(2,)", le<uint16_t>({65535, 1})), "t").tensor;
  CHECK(u2.scalar_type() == torch::kInt32);
  CHECK(u2[0].item<int>() == 65535);
  auto u2be = io::decode_npy(npy(">u2", false, "(1,)", bytes({0xFF, 0xFE})), "t").tensor;
  CHECK(u2be[0].item<int>() == 65534);
  auto u4 = io::decode_npy(npy("<u4", false, "(1,)", le<uint32_t>({4294967295u})), "t").tensor;
  CHECK(u4.scalar_type() == torch::kInt64);
  CHECK(u4[0].item<int64_t>() == 4294967295LL);
  auto u8 = io::decode_npy(npy("<u8", false, "(1,)", le<uint64_t>({123456789012ULL})), "t").tensor;
  CHECK(u8.scalar_type() == torch::kInt64);
  CHECK(u8[0].item<int64_t>() == 123456789012LL);
  CHECK_THAT(error_of([] { io::decode_npy(npy("<u8", false, "(1,)", le<uint64_t>({1ULL << 63})), "big.npy"); }),
             Contains("big.npy: uint64 values above 2^63-1"));

  // numpy bools are bytes; any non-zero byte is true.
  auto b = io::decode_npy(npy("|b1", false, "(3,)", bytes({0, 1, 2})), "t").tensor;
  CHECK(b.scalar_type() == torch::kBool);
  CHECK(!b[0].item<bool>());
  CHECK(b[1].item<bool>());
  CHECK(b[2].item<bool>());
}

TEST_CASE("npy: float16/32/64, big-endian floats, 0-d arrays, versions 2.0 and 3.0", "[npy]") {
  // float16 1.0 = 0x3C00, -2.0 = 0xC000, 0.5 = 0x3800.
  auto h = io::decode_npy(npy("<f2", false, "(3,)", bytes({0x00, 0x3C, 0x00, 0xC0, 0x00, 0x38})), "t").tensor;
  CHECK(h.scalar_type() == torch::kHalf);
  CHECK(h.to(torch::kFloat)[0].item<float>() == 1.0f);
  CHECK(h.to(torch::kFloat)[1].item<float>() == -2.0f);
  CHECK(h.to(torch::kFloat)[2].item<float>() == 0.5f);

  // Big-endian float64 1.5 = 3F F8 00 ...
  auto d = io::decode_npy(npy(">f8", false, "(1,)", bytes({0x3F, 0xF8, 0, 0, 0, 0, 0, 0})), "t").tensor;
  CHECK(d.scalar_type() == torch::kDouble);
  CHECK(d[0].item<double>() == 1.5);
  // Big-endian float32 -0.25 = BE 80 00 00.
  auto f = io::decode_npy(npy(">f4", false, "(1,)", bytes({0xBE, 0x80, 0, 0})), "t").tensor;
  CHECK(f.scalar_type() == torch::kFloat);
  CHECK(f[0].item<float>() == -0.25f);

  auto scalar = io::decode_npy(npy("<f8", false, "()", le<double>({120.0})), "t");
  CHECK(scalar.shape.empty());
  CHECK(scalar.tensor.dim() == 0);
  CHECK(scalar.tensor.item<double>() == 120.0);

  for (int major : {2, 3}) {
    auto v = io::decode_npy(npy("<f4", false, "(2, 1)", le<float>({3.5f, -1.0f}), major), "t").tensor;
    CHECK(v.sizes() == torch::IntArrayRef({2, 1}));
    CHECK(v[0][0].item<float>() == 3.5f);
    CHECK(v[1][0].item<float>() == -1.0f);
  }
  // A zero dimension makes no elements, but the other dimensions still make the strides: they must fit in int64
  // (a shape like this crashed inside LibTorch; found by fuzz-npy).
  CHECK_THAT(error_of([] { io::decode_npy(npy("<f4", false, "(99990, 0, 8099999999999160, 22)", ""), "z.npy"); }),
             Contains("z.npy: shape (99990, 0, 8099999999999160, 22) is too large"));
  CHECK(io::decode_npy(npy("<f4", false, "(7, 0, 1000000, 9)", ""), "t").tensor.numel() == 0);
  auto empty = io::decode_npy(npy("<f4", false, "(0, 3)", ""), "t").tensor;
  CHECK(empty.sizes() == torch::IntArrayRef({0, 3}));
}

TEST_CASE("npy: Fortran order becomes C order", "[npy]") {
  // [[1, 2, 3], [4, 5, 6]] stored column by column.
  auto t = io::decode_npy(npy("<i4", true, "(2, 3)", le<int32_t>({1, 4, 2, 5, 3, 6})), "t").tensor;
  CHECK(t.is_contiguous());
  CHECK(t.equal(torch::tensor({{1, 2, 3}, {4, 5, 6}}, torch::kInt32)));

  // 3-d: element (i, j, k) = 100 i + 10 j + k sits at i + 2 j + 6 k in Fortran order; big-endian int16.
  std::string data(2 * 3 * 4 * 2, '\0');
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 3; ++j)
      for (int k = 0; k < 4; ++k) {
        const int v = 100 * i + 10 * j + k;
        const int at = i + 2 * j + 6 * k;
        data[2 * at] = static_cast<char>(v >> 8);
        data[2 * at + 1] = static_cast<char>(v & 0xFF);
      }
  auto t3 = io::decode_npy(npy(">i2", true, "(2, 3, 4)", data), "t").tensor;
  REQUIRE(t3.sizes() == torch::IntArrayRef({2, 3, 4}));
  CHECK(t3[1][2][3].item<int>() == 123);
  CHECK(t3[0][1][2].item<int>() == 12);
  CHECK(t3[1][0][1].item<int>() == 101);
  CHECK(t3.is_contiguous());
}

TEST_CASE("npy: unicode and bytes arrays are strings; object arrays are refused", "[npy]") {
  // AMASS 'gender': a 0-d '<U6' "female" (UTF-32 LE code units).
  std::string female;
  for (char c : std::string("female")) female += std::string(1, c) + std::string(3, '\0');
  auto g = io::decode_npy(npy("<U6", false, "()", female), "t");
  CHECK(g.is_text());
  CHECK(g.strings == std::vector<std::string>{"female"});

  // ['ab', 'c\u00e9'] as '>U2': shorter items are NUL-padded; non-ASCII comes out as UTF-8.
  auto u =
      io::decode_npy(npy(">U2", false, "(2,)", bytes({0, 0, 0, 'a', 0, 0, 0, 'b', 0, 0, 0, 'c', 0, 0, 0, 0xE9})), "t");
  CHECK(u.strings == std::vector<std::string>{"ab", "c\xC3\xA9"});
  auto s = io::decode_npy(npy("|S3", false, "(2,)", std::string("abcx\0\0", 6)), "t");
  CHECK(s.strings == std::vector<std::string>{"abc", "x"});

  CHECK_THAT(error_of([] { io::decode_npy(npy("|O", false, "(2,)", std::string(16, '\0')), "obj.npy"); }),
             Contains("obj.npy: object arrays") && Contains("pickled"));
  // Zero-width strings take no bytes of the file: 128 bytes of '|S0' with shape (1e8,) became 3.3 GB.
  CHECK(error_of([] { io::decode_npy(npy("|S0", false, "(100000000,)", ""), "s0.npy"); }) ==
        "s0.npy: dtype '|S0' has zero bytes per item; expected strings of at least one character");
  CHECK_THAT(error_of([] { io::decode_npy(npy("<U0", false, "(7,)", ""), "u0.npy"); }),
             Contains("'<U0' has zero bytes"));
  test::TempDir dir("npy-text");
  const auto p = dir.file("g.npy");
  fs::write_file_atomic(p, npy("<U6", false, "()", female));
  CHECK_THAT(error_of([&] { io::read_npy(p); }), Contains(p + ": holds a text array") && Contains("<U6"));
  CHECK(io::read_npy_array(p).strings[0] == "female");
}

TEST_CASE("npy: corrupt files name the file and the problem", "[npy]") {
  test::TempDir dir("npy-errors");
  const auto bad_magic = dir.write("a.npy", "hello, not numpy");
  CHECK_THAT(error_of([&] { io::read_npy(bad_magic); }), Contains(bad_magic + ": not a .npy file"));
  const auto trunc = dir.file("b.npy");
  fs::write_file_atomic(trunc, npy("<f4", false, "(10,)", std::string(12, '\0')));
  CHECK_THAT(error_of([&] { io::read_npy(trunc); }),
             Contains(trunc + ": truncated array data: shape (10,) needs 40 bytes, found 12"));
  const auto extra = dir.file("c.npy");
  fs::write_file_atomic(extra, npy("<f4", false, "(1,)", std::string(8, '\0')));
  CHECK_THAT(error_of([&] { io::read_npy(extra); }), Contains("4 bytes more than shape (1,) needs"));
  std::string v9 = npy("<f4", false, "(1,)", std::string(4, '\0'));
  v9[6] = 9;
  CHECK_THAT(error_of([&] { io::decode_npy(v9, "v9.npy"); }), Contains("v9.npy: .npy format version 9.0"));
  CHECK_THAT(error_of([] { io::decode_npy(npy("<c8", false, "(1,)", std::string(8, '\0')), "c.npy"); }),
             Contains("complex dtype '<c8'"));
  std::string structured = npy("<f4", false, "(1,)", std::string(4, '\0'));
  const auto at = structured.find("'<f4'");
  structured.replace(at, 5, "[('x', '<f4')]");
  CHECK_THAT(error_of([&] { io::decode_npy(structured, "s.npy"); }),
             Contains("s.npy: bad .npy header") && Contains("structured dtypes"));
  std::string header_cut = npy("<f4", false, "(1,)", "").substr(0, 30);
  CHECK_THAT(error_of([&] { io::decode_npy(header_cut, "h.npy"); }), Contains("h.npy: truncated .npy header"));
  CHECK_THAT(error_of([&] { io::read_npy(dir.file("missing.npy")); }), Contains("missing.npy: no such file"));
}

TEST_CASE("npy: write then read gives the same tensor for every supported type", "[npy]") {
  test::TempDir dir("npy-roundtrip");
  torch::manual_seed(3);
  const std::vector<torch::Tensor> cases = {
      torch::randn({4, 5}),
      torch::randn({2, 3, 4}, torch::kDouble),
      torch::randn({7}).to(torch::kHalf),
      torch::randint(-1000, 1000, {3, 3}, torch::kInt64),
      torch::randint(-1000, 1000, {6}, torch::kInt32),
      torch::randint(-100, 100, {6}, torch::kInt16),
      torch::randint(-100, 100, {6}, torch::kInt8),
      torch::randint(0, 255, {6}, torch::kUInt8),
      torch::tensor({true, false, true}),
      torch::tensor(2.5),        // 0-d
      torch::randn({5, 4}).t(),  // not contiguous: written in C order of its logical layout
      torch::zeros({0, 2}),
  };
  for (size_t i = 0; i < cases.size(); ++i) {
    const auto p = dir.file("t" + std::to_string(i) + ".npy");
    io::write_npy(p, cases[i]);
    const auto back = io::read_npy(p);
    INFO("case " << i << " " << cases[i].scalar_type());
    CHECK(back.scalar_type() == cases[i].scalar_type());
    CHECK(back.sizes() == cases[i].sizes());
    CHECK(back.equal(cases[i]));
  }
  // The header is numpy's: version 1.0, dict text, data aligned to 64 bytes.
  const std::string b = io::encode_npy(torch::zeros({2, 3}));
  CHECK(b.compare(0, 8, std::string("\x93NUMPY\x01\x00", 8)) == 0);
  CHECK(b.find("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }") == 10);
  CHECK(b.size() == 128 + 24);  // 10 + 60 header characters + '\n' round up to 128
  CHECK(b[127] == '\n');
  CHECK(io::encode_npy(torch::zeros({3})).find("'shape': (3,), }") != std::string::npos);
  CHECK(io::encode_npy(torch::tensor(1.0)).find("'shape': (), }") != std::string::npos);
  CHECK(!fs::exists(dir.file("t0.npy.tmp-" + std::to_string(::getpid()))));
}

TEST_CASE("npz: write is deflated and atomic; read returns the arrays; require names what is there", "[npy]") {
  test::TempDir dir("npz-roundtrip");
  const auto p = dir.file("a.npz");
  std::map<std::string, torch::Tensor> m;
  m["poses"] = torch::arange(12, torch::kDouble).reshape({3, 4});
  m["zeros"] = torch::zeros({1000});
  m["fps"] = torch::tensor(30.0);
  io::write_npz(p, m);
  CHECK(!fs::exists(p + ".tmp-" + std::to_string(::getpid())));
  const auto back = io::read_npz(p);
  REQUIRE(back.size() == 3);
  CHECK(back.at("poses").equal(m["poses"]));
  CHECK(back.at("zeros").equal(m["zeros"]));
  CHECK(back.at("fps").item<double>() == 30.0);

  // Entries are named KEY.npy and deflated (4000 zero bytes shrink a lot).
  int err = 0;
  zip_t* z = zip_open(p.c_str(), ZIP_RDONLY, &err);
  REQUIRE(z != nullptr);
  zip_stat_t st;
  REQUIRE(zip_stat(z, "zeros.npy", 0, &st) == 0);
  CHECK(st.comp_method == ZIP_CM_DEFLATE);
  CHECK(st.comp_size < 200);
  zip_discard(z);

  CHECK(&io::require(back, "poses", p) == &back.at("poses"));
  CHECK_THAT(error_of([&] { io::require(back, "trans", p); }),
             Contains(p + ": no numeric array 'trans'") && Contains("arrays present: fps, poses, zeros"));

  io::write_npz(dir.file("empty.npz"), {});
  CHECK(io::read_npz(dir.file("empty.npz")).empty());
  const auto not_zip = dir.write("x.npz", "not a zip at all");
  CHECK_THAT(error_of([&] { io::read_npz(not_zip); }), Contains(not_zip + ": not a readable .npz (zip) archive"));
  // An entry that is not an npy names the archive and the entry.
  zip_t* w = zip_open(dir.file("bad.npz").c_str(), ZIP_CREATE | ZIP_TRUNCATE, &err);
  REQUIRE(w != nullptr);
  static const char junk[] = "junk";
  zip_file_add(w, "junk.npy", zip_source_buffer(w, junk, 4, 0), 0);
  REQUIRE(zip_close(w) == 0);
  CHECK_THAT(error_of([&] { io::read_npz(dir.file("bad.npz")); }),
             Contains(dir.file("bad.npz") + ": junk.npy: not a .npy file"));
}

TEST_CASE("npy: HumanML3D files read with their shapes and values", "[npy]") {
  const auto root = test::shared_data();
  if (!ude2::test::have_input(!root.empty(), "../shared/data")) return;
  const auto vecs = io::read_npy(root + "/humanml3d/new_joint_vecs/012314.npy");
  CHECK(vecs.scalar_type() == torch::kFloat);
  REQUIRE(vecs.sizes() == torch::IntArrayRef({170, 263}));
  // Values decoded from the file's bytes independently (little-endian float32 after the 128-byte header).
  CHECK(vecs[0][0].item<float>() == Approx(0.10637325793504715));
  CHECK(vecs[0][1].item<float>() == Approx(-0.0020943034905940294));
  CHECK(vecs[0][3].item<float>() == Approx(0.8369992971420288));  // root height
  CHECK(vecs[169][262].item<float>() == 1.0f);                    // foot contact flag

  const auto joints = io::read_npy(root + "/humanml3d/new_joints/012314.npy");
  REQUIRE(joints.sizes() == torch::IntArrayRef({170, 22, 3}));
  CHECK(joints[0][0][0].item<float>() == 0.0f);
  CHECK(joints[0][0][1].item<float>() == Approx(0.8369992971420288));
  CHECK(joints[0][1][0].item<float>() == Approx(0.0805792286992073));
  CHECK(joints[169][21][2].item<float>() == Approx(0.3263799548149109));
  // The vector's root height is the joints' root height.
  CHECK(vecs[0][3].item<float>() == joints[0][0][1].item<float>());

  const auto mean = io::read_npy(root + "/humanml3d/Mean.npy");
  const auto std_ = io::read_npy(root + "/humanml3d/Std.npy");
  REQUIRE(mean.sizes() == torch::IntArrayRef({263}));
  REQUIRE(std_.sizes() == torch::IntArrayRef({263}));
  CHECK(mean[3].item<float>() == Approx(0.938550591468811));
  CHECK(mean[262].item<float>() == Approx(0.8610690236091614));
  CHECK(std_[0].item<float>() == Approx(0.012825564481317997));
  CHECK(std_[262].item<float>() == Approx(0.35593265295028687));
  CHECK(std_.min().item<float>() > 0.0f);
  // Any truncation of a real file is a UserError naming it.
  const std::string bytes = fs::read_file(root + "/humanml3d/Mean.npy");
  for (size_t cut = 0; cut < bytes.size(); cut += 7) {
    CHECK_THAT(error_of([&] { io::decode_npy(bytes.substr(0, cut), "Mean.npy"); }), Contains("Mean.npy: "));
  }
}

TEST_CASE("npz: the AMASS sample reads numbers and strings", "[npy]") {
  const auto root = test::shared_data();
  if (!ude2::test::have_input(!root.empty(), "../shared/data")) return;
  const auto path = root + "/amass/amass_sample.npz";
  const auto m = io::read_npz(path);
  const auto& poses = io::require(m, "poses", path);
  CHECK(poses.scalar_type() == torch::kDouble);
  REQUIRE(poses.sizes() == torch::IntArrayRef({500, 156}));
  CHECK(poses[0][0].item<double>() == Approx(0.05087002669985797).epsilon(1e-12));
  CHECK(poses[0][1].item<double>() == Approx(-2.2855703877409073).epsilon(1e-12));
  CHECK(poses[0][2].item<double>() == Approx(-2.3427073446687143).epsilon(1e-12));
  const auto& trans = io::require(m, "trans", path);
  REQUIRE(trans.sizes() == torch::IntArrayRef({500, 3}));
  CHECK(trans[0][1].item<double>() == Approx(1.2905024009368664).epsilon(1e-12));
  CHECK(io::require(m, "betas", path).sizes() == torch::IntArrayRef({16}));
  CHECK(io::require(m, "betas", path)[0].item<double>() == Approx(-0.21349040726320656).epsilon(1e-12));
  CHECK(io::require(m, "mocap_framerate", path).dim() == 0);
  CHECK(io::require(m, "mocap_framerate", path).item<double>() == 120.0);
  const auto& vids = io::require(m, "vids", path);
  CHECK(vids.scalar_type() == torch::kInt64);
  CHECK(vids[0].item<int64_t>() == 4418);
  CHECK(vids[2].item<int64_t>() == 4439);
  CHECK(m.count("gender") == 0);  // text: not a tensor

  const auto s = io::read_npz_strings(path);
  CHECK(s.at("gender") == std::vector<std::string>{"female"});
  REQUIRE(s.at("labels").size() == 38);
  CHECK(s.at("labels")[0] == "LFWT");
  CHECK(s.at("labels")[4] == "RANK");
  const auto all = io::read_npz_arrays(path);
  CHECK(all.size() == 9);
  CHECK(io::require(all, "gender", path).descr == "<U6");
  CHECK_THAT(error_of([&] { io::require(m, "gender", path); }),
             Contains(path + ": no numeric array 'gender'") && Contains("betas, dmpls"));
}

TEST_CASE("npz: an entry whose header claims more bytes than its data can hold is refused before reading",
          "[npy][errors]") {
  test::TempDir dir("npz-claim");
  const auto p = dir.file("claim.npz");
  io::write_npz(p, {{"a", torch::zeros({4})}});
  std::string b = fs::read_file(p);
  // The uncompressed size in the local header and in the central directory: 2,000,000,000 (was read as 2.26 GB).
  const auto put32 = [&](size_t at, uint32_t v) {
    for (int k = 0; k < 4; ++k) b[at + k] = static_cast<char>((v >> (8 * k)) & 0xFF);
  };
  const size_t local = b.find("PK\x03\x04"), central = b.find("PK\x01\x02");
  REQUIRE(local != std::string::npos);
  REQUIRE(central != std::string::npos);
  put32(local + 22, 2000000000u);
  put32(central + 24, 2000000000u);
  fs::write_file_atomic(p, b);
  CHECK_THAT(error_of([&] { io::read_npz(p); }),
             Contains(p + ": a.npy: zip entry claims 2000000000 bytes from ") && Contains("(corrupt archive)"));
}

TEST_CASE("npz text entries: 0-d unicode arrays as numpy writes a str", "[npy][io]") {
  test::TempDir dir("npz-text");
  const std::string p = dir.file("t.npz");
  io::write_npz(p, {{"x", torch::ones({2})}},
                {{"gender", "neutral"}, {"empty", ""}, {"name", "Zo\xc3\xab \xe2\x82\xac"}});
  const auto a = io::read_npz_arrays(p);
  CHECK(a.at("gender").descr == "<U7");
  CHECK(a.at("gender").strings == std::vector<std::string>{"neutral"});
  CHECK(a.at("empty").descr == "<U1");
  CHECK(a.at("empty").strings == std::vector<std::string>{""});
  CHECK(a.at("name").descr == "<U5");
  CHECK(a.at("name").strings == std::vector<std::string>{"Zo\xc3\xab \xe2\x82\xac"});
  CHECK_THAT(test::error_of([&] {
               io::write_npz(dir.file("bad.npz"), {}, {{"g", "a\xff"}});
             }),
             Contains(dir.file("bad.npz") + ": g: text is not UTF-8 (byte 1)"));
  CHECK_THAT(test::error_of([&] {
               io::write_npz(dir.file("bad.npz"), {{"g", torch::ones({1})}}, {{"g", "a"}});
             }),
             Contains("entry 'g' given as an array and as text"));
  CHECK_FALSE(fs::exists(dir.file("bad.npz")));
}

TEST_CASE("npz: info reads headers, not arrays; an allocation that fails is a one-line exit 2 naming the file and size",
          "[npy][errors]") {
  // On 61b5dd4 `ude2-data info` inflated every array: a 4.5 MB npz whose entry inflates to 1 GiB (written by Python,
  // as a mutated archive could) asked for 1,048,576,000 bytes in one piece, and under an address-space limit ended
  // in "internal error: ... DefaultCPUAllocator: can't allocate memory" with exit 1.
  test::TempDir dir("npz-big");
  const std::string script = dir.write("big.py", R"(import sys, zipfile, struct
n = 262144000
hdr = "{'descr': '<f4', 'fortran_order': False, 'shape': (%d,), }" % n
hdr += " " * (64 - (10 + len(hdr) + 1) % 64) + "\n"
with zipfile.ZipFile(sys.argv[1], "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
    with z.open("poses.npy", "w", force_zip64=True) as f:
        f.write(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(hdr)) + hdr.encode())
        chunk = bytes(1 << 24)
        for _ in range(n * 4 // len(chunk)): f.write(chunk)
)");
  const std::string big = dir.file("big.npz");
  REQUIRE(test::run_command("/usr/bin/python3 " + script + " " + big).status == 0);
  REQUIRE(std::filesystem::file_size(big) < 8u << 20);
  const std::string data = test::program("ude2-data");
  // 1.2 GB of address space: the program and LibTorch fit, a 1 GiB array does not.
  auto r = test::run_command("(ulimit -v 1200000; " + data + " info " + big + ") 2>&1");
  INFO(r.output);
  CHECK(r.status == 0);
  CHECK_THAT(r.output, Contains("1 arrays\n  poses: <f4 [262144000]"));
  r = test::run_command("(ulimit -v 1200000; " + data + " convert " + big + " " + dir.file("out.bvh") + ") 2>&1");
  INFO(r.output);
  CHECK(r.status == 2);
  // 62 pieces of 16 MiB and the 128-byte header: 1,040,187,520 bytes.
  CHECK(r.output == "error: " + big + ": poses.npy: cannot allocate memory for this entry's 1040187520 bytes\n");
  CHECK_FALSE(std::filesystem::exists(dir.file("out.bvh")));
}
