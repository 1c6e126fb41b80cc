#include <cairo/cairo.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <torch/torch.h>

#include "core/fs.h"
#include "helpers.h"
#include "render/figures.h"

using namespace ude2;
using Catch::Matchers::Contains;
using ude2::test::error_of;

namespace {

// A decoded PNG: size and 0x00RRGGBB pixels.
struct Image {
  int width = 0, height = 0;
  std::vector<uint32_t> pixels;
  uint32_t at(int x, int y) const { return pixels[static_cast<size_t>(y) * width + x]; }
};

Image decode(const std::string& path) {
  cairo_surface_t* s = cairo_image_surface_create_from_png(path.c_str());
  REQUIRE(cairo_surface_status(s) == CAIRO_STATUS_SUCCESS);
  Image im;
  im.width = cairo_image_surface_get_width(s);
  im.height = cairo_image_surface_get_height(s);
  const int stride = cairo_image_surface_get_stride(s);
  const unsigned char* data = cairo_image_surface_get_data(s);
  im.pixels.resize(static_cast<size_t>(im.width) * im.height);
  for (int y = 0; y < im.height; ++y)
    for (int x = 0; x < im.width; ++x)
      im.pixels[static_cast<size_t>(y) * im.width + x] =
          reinterpret_cast<const uint32_t*>(data + static_cast<size_t>(y) * stride)[x] & 0xFFFFFFu;
  cairo_surface_destroy(s);
  return im;
}

bool near_colour(uint32_t px, int r, int g, int b, int tol = 6) {
  return std::abs(static_cast<int>((px >> 16) & 0xFF) - r) <= tol &&
         std::abs(static_cast<int>((px >> 8) & 0xFF) - g) <= tol && std::abs(static_cast<int>(px & 0xFF) - b) <= tol;
}

constexpr uint32_t kWhite = 0xFFFFFF;
// The bar colour of the histogram (0.16, 0.38, 0.67).
bool is_bar(uint32_t px) { return near_colour(px, 41, 97, 171, 3); }

}  // namespace

TEST_CASE("figures: activation histogram decodes with its size, bars sorted and on a log axis", "[figures]") {
  test::TempDir dir("eval-figures-hist");
  const std::string path = dir.file("hist.png");
  // Unsorted on purpose: drawn as 100, 10, 1, 0 over ranks 1..4.
  render::write_activation_histogram({1, 0, 100, 10}, path, "torso codes");
  REQUIRE(fs::exists(path));
  const Image im = decode(path);
  CHECK(im.width == render::kHistogramSize.width);
  CHECK(im.height == render::kHistogramSize.height);
  // Layout at 800x480: plot x in [80, 773.3], y in [40, 426.7]; decades -1..2 (a quarter decade below 1).
  // Four bars of 173 px. Bar 1 (100) reaches the top; bar 3 (1) a third of the height; bar 4 (0) is absent.
  CHECK(is_bar(im.at(166, 60)));
  CHECK(is_bar(im.at(166, 233)));
  CHECK(is_bar(im.at(340, 233)));    // bar 2 (10): top at y = 169
  CHECK(im.at(340, 150) == kWhite);  // above bar 2
  CHECK(im.at(513, 233) == kWhite);  // above bar 3 (top at y = 298)
  CHECK(is_bar(im.at(513, 380)));
  CHECK(im.at(686, 380) == kWhite);  // code 4 was never used
  // Nothing is written when the input is wrong, and the message says why.
  const std::string bad = dir.file("bad.png");
  CHECK_THAT(error_of([&] { render::write_activation_histogram({}, bad, "t"); }), Contains("counts is empty"));
  CHECK_THAT(error_of([&] {
               render::write_activation_histogram({1, -2}, bad, "t");
             }),
             Contains("counts[1] = -2") && Contains(">= 0"));
  CHECK_THAT(error_of([&] { render::write_activation_histogram({1}, bad, "t", {100, 100}); }), Contains("minimum"));
  CHECK(!fs::exists(bad));
  CHECK_THAT(error_of([&] { render::write_activation_histogram({1}, dir.file("no/such/dir/h.png"), "t"); }),
             Contains("h.png"));
}

TEST_CASE("figures: activation histogram of a full codebook, all unused, custom size", "[figures]") {
  test::TempDir dir("eval-figures-hist2");
  std::vector<double> counts(1024);
  for (size_t k = 0; k < counts.size(); ++k) counts[k] = k % 3 == 0 ? 0 : std::exp(0.01 * k);
  render::write_activation_histogram(counts, dir.file("a.png"), "1024 codes", {1200, 500});
  const Image a = decode(dir.file("a.png"));
  CHECK(a.width == 1200);
  CHECK(a.height == 500);
  render::write_activation_histogram(std::vector<double>(8, 0.0), dir.file("b.png"), "unused");
  const Image b = decode(dir.file("b.png"));
  int bars = 0;
  for (uint32_t px : b.pixels) bars += is_bar(px);
  CHECK(bars == 0);
}

TEST_CASE("figures: similarity matrix heat map with colour bar", "[figures]") {
  test::TempDir dir("eval-figures-sim");
  const std::string path = dir.file("sim.png");
  auto sim = torch::tensor({1.0, 0.2, -0.5, 0.2, 1.0, 0.3, -0.5, 0.3, 1.0}).reshape({3, 3});
  render::write_similarity_matrix(
      sim, {"a person walks forward quickly", "a person walks backward quickly", "a person runs"}, path,
      "text embeddings");
  const Image im = decode(path);
  CHECK(im.width == render::kSimilaritySize.width);
  CHECK(im.height == render::kSimilaritySize.height);
  // The maximum (1.0) is viridis(1) = #FDE725 and the minimum (-0.5) viridis(0) = #440154; both fill big areas.
  int top = 0, bottom = 0;
  for (uint32_t px : im.pixels) {
    top += near_colour(px, 253, 231, 37, 2);
    bottom += near_colour(px, 68, 1, 84, 2);
  }
  CHECK(top > 3 * 10000);     // three diagonal cells of well over 100 x 100 px
  CHECK(bottom > 2 * 10000);  // two off-diagonal cells

  double r, g, b;
  render::viridis(0.5, r, g, b);
  CHECK(r == Approx(33 / 255.0));
  CHECK(g == Approx(145 / 255.0));
  CHECK(b == Approx(140 / 255.0));
  render::viridis(1 / 16.0, r, g, b);  // halfway between the first two samples
  CHECK(g == Approx(23 / 255.0));

  CHECK_THAT(error_of([&] {
               render::write_similarity_matrix(torch::zeros({2, 3}), {}, path, "t");
             }),
             Contains("square [N, N]"));
  CHECK_THAT(error_of([&] {
               render::write_similarity_matrix(torch::zeros({2, 2}), {"x"}, path, "t");
             }),
             Contains("1 labels for 2 rows"));
  auto nan = torch::zeros({2, 2});
  nan[0][1] = NAN;
  CHECK_THAT(error_of([&] { render::write_similarity_matrix(nan, {}, path, "t"); }), Contains("non-finite"));
  // A constant matrix and a large one (no cell values, sparse labels) still draw.
  render::write_similarity_matrix(torch::ones({4, 4}), {}, dir.file("c.png"), "constant");
  render::write_similarity_matrix(torch::rand({40, 40}), {}, dir.file("d.png"), "40", {600, 400});
  CHECK(decode(dir.file("d.png")).width == 600);
}
