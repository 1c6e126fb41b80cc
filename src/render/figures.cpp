#include "render/figures.h"

#include <cairo/cairo.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <memory>

#include "core/error.h"
#include "core/fs.h"

namespace ude2::render {

namespace {

// An owned cairo surface + context; the PNG is encoded into memory and written atomically.
class Canvas {
 public:
  Canvas(int width, int height)
      : surface_(cairo_image_surface_create(CAIRO_FORMAT_RGB24, width, height)), cr_(cairo_create(surface_)) {
    cairo_set_source_rgb(cr_, 1, 1, 1);
    cairo_paint(cr_);
    cairo_select_font_face(cr_, "sans", CAIRO_FONT_SLANT_NORMAL, CAIRO_FONT_WEIGHT_NORMAL);
  }
  ~Canvas() {
    cairo_destroy(cr_);
    cairo_surface_destroy(surface_);
  }
  Canvas(const Canvas&) = delete;
  Canvas& operator=(const Canvas&) = delete;
  cairo_t* cr() const { return cr_; }

  void save_png(const std::string& path) {
    cairo_surface_flush(surface_);
    std::string bytes;
    auto append = [](void* closure, const unsigned char* data, unsigned int length) -> cairo_status_t {
      static_cast<std::string*>(closure)->append(reinterpret_cast<const char*>(data), length);
      return CAIRO_STATUS_SUCCESS;
    };
    const cairo_status_t status = cairo_surface_write_to_png_stream(surface_, append, &bytes);
    if (status != CAIRO_STATUS_SUCCESS)
      throw UserError(file_error(path, std::string("cannot encode PNG (") + cairo_status_to_string(status) + ")"));
    fs::write_file_atomic(path, bytes);
  }

 private:
  cairo_surface_t* surface_;
  cairo_t* cr_;
};

enum class Align { left, center, right };

// Text with its baseline at y; horizontally aligned on x.
void text(cairo_t* cr, const std::string& s, double x, double y, double font_size, Align align = Align::left) {
  cairo_set_font_size(cr, font_size);
  cairo_text_extents_t ext;
  cairo_text_extents(cr, s.c_str(), &ext);
  double x0 = x;
  if (align == Align::center) x0 = x - ext.x_advance / 2;
  if (align == Align::right) x0 = x - ext.x_advance;
  cairo_move_to(cr, x0, y);
  cairo_show_text(cr, s.c_str());
}

// Text rotated by -90 degrees (reading upwards), centred on (x, y).
void text_vertical(cairo_t* cr, const std::string& s, double x, double y, double font_size) {
  cairo_save(cr);
  cairo_translate(cr, x, y);
  cairo_rotate(cr, -M_PI / 2);
  text(cr, s, 0, 0, font_size, Align::center);
  cairo_restore(cr);
}

double text_width(cairo_t* cr, const std::string& s, double font_size) {
  cairo_set_font_size(cr, font_size);
  cairo_text_extents_t ext;
  cairo_text_extents(cr, s.c_str(), &ext);
  return ext.x_advance;
}

void line(cairo_t* cr, double x0, double y0, double x1, double y1) {
  cairo_move_to(cr, x0, y0);
  cairo_line_to(cr, x1, y1);
  cairo_stroke(cr);
}

// A step of 1, 2 or 5 x 10^m giving about `target` ticks over `range`.
double nice_step(double range, int target) {
  const double raw = range / std::max(1, target);
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 5.0, 10.0})
    if (m * mag >= raw) return m * mag;
  return 10 * mag;
}

// Decade label: 1, 10, 100, 1000, 10000, then 1e5...; 0.1, 0.01, then 1e-3...
std::string decade_label(int k) {
  char buf[32];
  if (k >= 0 && k <= 4) std::snprintf(buf, sizeof buf, "%.0f", std::pow(10.0, k));
  else if (k < 0 && k >= -2) std::snprintf(buf, sizeof buf, "%.*f", -k, std::pow(10.0, k));
  else std::snprintf(buf, sizeof buf, "1e%d", k);
  return buf;
}

std::string format_tick(double v, double step) {
  char buf[32];
  const int decimals = step >= 1 ? 0 : static_cast<int>(std::ceil(-std::log10(step) - 1e-9));
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

// Shorten to at most `max_width` pixels, ending in "...".
std::string fit_text(cairo_t* cr, const std::string& s, double font_size, double max_width) {
  if (text_width(cr, s, font_size) <= max_width) return s;
  std::string t = s;
  while (!t.empty() && text_width(cr, t + "...", font_size) > max_width) {
    t.pop_back();
    while (!t.empty() && (static_cast<unsigned char>(t.back()) & 0xC0) == 0x80) t.pop_back();  // whole UTF-8 chars
  }
  return t + "...";
}

}  // namespace

void viridis(double t, double& r, double& g, double& b) {
  // Nine evenly spaced samples of matplotlib's viridis (#440154 ... #FDE725).
  static const double samples[9][3] = {{68, 1, 84},    {71, 45, 123}, {59, 82, 139},  {44, 114, 142}, {33, 145, 140},
                                       {40, 174, 128}, {94, 201, 98}, {173, 220, 48}, {253, 231, 37}};
  if (!std::isfinite(t)) t = 0;
  t = std::clamp(t, 0.0, 1.0) * 8;
  const int i = std::min(7, static_cast<int>(t));
  const double f = t - i;
  r = ((1 - f) * samples[i][0] + f * samples[i + 1][0]) / 255;
  g = ((1 - f) * samples[i][1] + f * samples[i + 1][1]) / 255;
  b = ((1 - f) * samples[i][2] + f * samples[i + 1][2]) / 255;
}

void write_activation_histogram(const std::vector<double>& counts, const std::string& path, const std::string& title,
                                const PlotSize& size) {
  if (counts.empty()) throw UserError(file_error(path, "activation histogram: no codes (counts is empty)"));
  for (size_t k = 0; k < counts.size(); ++k)
    if (!std::isfinite(counts[k]) || counts[k] < 0)
      throw UserError(file_error(path, "activation histogram: counts[" + std::to_string(k) +
                                           "] = " + std::to_string(counts[k]) + ", expected a finite number >= 0"));
  if (size.width < 200 || size.height < 150)
    throw UserError(file_error(path, "activation histogram: size " + std::to_string(size.width) + "x" +
                                         std::to_string(size.height) + " is below the minimum 200x150"));

  std::vector<double> sorted = counts;
  std::sort(sorted.begin(), sorted.end(), [](double a, double b) { return a > b; });
  const int64_t n = static_cast<int64_t>(sorted.size());
  const int64_t active = std::count_if(sorted.begin(), sorted.end(), [](double v) { return v > 0; });

  // Log y range: whole decades around the positive values.
  int k_lo = 0, k_hi = 1;
  if (active > 0) {
    const double vmax = sorted.front(), vmin = sorted[active - 1];
    // A quarter decade of room below the smallest bar, so a count of exactly 10^k still shows.
    k_lo = static_cast<int>(std::floor(std::log10(vmin) - 0.25));
    k_hi = static_cast<int>(std::ceil(std::log10(vmax)));
    if (k_hi <= k_lo) k_hi = k_lo + 1;
  }

  Canvas canvas(size.width, size.height);
  cairo_t* cr = canvas.cr();
  const double font = std::clamp(size.height / 36.0, 9.0, 16.0);
  const double left = 6 * font, right = 2 * font, top = 3 * font, bottom = 4 * font;
  const double x0 = left, x1 = size.width - right, y0 = size.height - bottom, y1 = top;
  const double pw = x1 - x0, ph = y0 - y1;
  auto X = [&](double rank) { return x0 + rank / n * pw; };  // rank in [0, n]
  auto Y = [&](double v) { return y0 - (std::log10(v) - k_lo) / (k_hi - k_lo) * ph; };

  // Light grid at the decades.
  cairo_set_line_width(cr, 1);
  cairo_set_source_rgb(cr, 0.88, 0.88, 0.88);
  for (int k = k_lo + 1; k < k_hi; ++k)
    line(cr, x0, std::round(Y(std::pow(10.0, k))) + 0.5, x1, std::round(Y(std::pow(10.0, k))) + 0.5);

  // Bars, one per code, from the bottom of the axis to its usage.
  cairo_set_source_rgb(cr, 0.16, 0.38, 0.67);
  for (int64_t i = 0; i < active; ++i) {
    const double bx0 = X(static_cast<double>(i)), bx1 = X(static_cast<double>(i + 1));
    const double gap = (bx1 - bx0) > 4 ? 1.0 : 0.0;
    const double top_y = Y(sorted[i]);
    cairo_rectangle(cr, bx0, top_y, std::max(0.6, bx1 - bx0 - gap), y0 - top_y);
  }
  cairo_fill(cr);

  // Axes box.
  cairo_set_source_rgb(cr, 0.1, 0.1, 0.1);
  cairo_set_line_width(cr, 1);
  cairo_rectangle(cr, x0 + 0.5, y1 + 0.5, pw, ph);
  cairo_stroke(cr);

  // Y ticks: labelled decades, minor ticks at 2..9 x 10^k.
  for (int k = k_lo; k <= k_hi; ++k) {
    const double y = std::round(Y(std::pow(10.0, k))) + 0.5;
    line(cr, x0 - 6, y, x0, y);
    text(cr, decade_label(k), x0 - 9, y + font * 0.35, font, Align::right);
    if (k == k_hi) break;
    for (int m = 2; m <= 9; ++m) {
      const double ym = std::round(Y(m * std::pow(10.0, k))) + 0.5;
      line(cr, x0 - 3, ym, x0, ym);
    }
  }

  // X ticks at nice ranks (1-based).
  const double step = std::max(1.0, nice_step(static_cast<double>(n), 8));
  for (double r = 0; r <= n + 1e-9; r += step) {
    const double rank = std::max(1.0, r);
    const double x = std::round(X(rank - 0.5)) + 0.5;
    line(cr, x, y0, x, y0 + 6);
    text(cr, format_tick(rank, 1), x, y0 + 6 + font * 1.1, font, Align::center);
  }

  // Labels, title, legend.
  text(cr, "code rank (sorted by activation, descending)", (x0 + x1) / 2, size.height - font * 1.0, font,
       Align::center);
  text_vertical(cr, "activation count (log scale)", font * 1.3, (y0 + y1) / 2, font);
  text(cr, title, (x0 + x1) / 2, top - font * 1.0, font * 1.2, Align::center);
  char legend[96];
  std::snprintf(legend, sizeof legend, "active %lld / %lld (%.1f%%)", static_cast<long long>(active),
                static_cast<long long>(n), 100.0 * active / n);
  text(cr, legend, x1 - font * 0.6, y1 + font * 1.5, font, Align::right);

  canvas.save_png(path);
}

void write_similarity_matrix(const torch::Tensor& sim_in, const std::vector<std::string>& labels,
                             const std::string& path, const std::string& title, const PlotSize& size) {
  if (!sim_in.defined() || sim_in.dim() != 2 || sim_in.size(0) != sim_in.size(1) || sim_in.size(0) < 1)
    throw UserError(file_error(path, "similarity matrix: expected a square [N, N] tensor with N >= 1, got " +
                                         (sim_in.defined() ? std::string(c10::str(sim_in.sizes())) : "none")));
  const int64_t n = sim_in.size(0);
  if (!labels.empty() && static_cast<int64_t>(labels.size()) != n)
    throw UserError(file_error(path, "similarity matrix: " + std::to_string(labels.size()) + " labels for " +
                                         std::to_string(n) + " rows"));
  if (size.width < 300 || size.height < 200)
    throw UserError(file_error(path, "similarity matrix: size " + std::to_string(size.width) + "x" +
                                         std::to_string(size.height) + " is below the minimum 300x200"));
  const torch::Tensor sim = sim_in.to(torch::kCPU, torch::kDouble).contiguous();
  if (!torch::isfinite(sim).all().item<bool>())
    throw UserError(file_error(path, "similarity matrix: non-finite entries"));
  const double* s = sim.data_ptr<double>();
  double lo = *std::min_element(s, s + n * n), hi = *std::max_element(s, s + n * n);
  if (hi - lo < 1e-12) {
    lo -= 1;
    hi += 1;
  }

  Canvas canvas(size.width, size.height);
  cairo_t* cr = canvas.cr();
  const double font = std::clamp(size.height / 50.0, 8.0, 14.0);
  const double top = 3.5 * font, bottom = 3 * font;
  const double bar_w = 1.6 * font, bar_gap = 1.5 * font, bar_labels = 4.5 * font;
  // Row labels get up to 40% of the width; the grid is square and takes what is left.
  std::vector<std::string> row_labels(n);
  for (int64_t i = 0; i < n; ++i) row_labels[i] = std::to_string(i) + (labels.empty() ? "" : "  " + labels[i]);
  const double max_label = 0.4 * size.width;
  double label_w = 0;
  for (auto& l : row_labels) {
    l = fit_text(cr, l, font, max_label);
    label_w = std::max(label_w, text_width(cr, l, font));
  }
  const double left = label_w + 1.2 * font;
  const double avail_w = size.width - left - bar_gap - bar_w - bar_labels - font;
  const double avail_h = size.height - top - bottom;
  const double grid = std::max(10.0, std::min(avail_w, avail_h));
  const double cell = grid / n;
  const double gx = left, gy = top;

  for (int64_t i = 0; i < n; ++i)
    for (int64_t j = 0; j < n; ++j) {
      double r, g, b;
      viridis((s[i * n + j] - lo) / (hi - lo), r, g, b);
      cairo_set_source_rgb(cr, r, g, b);
      cairo_rectangle(cr, gx + j * cell, gy + i * cell, cell + 0.3, cell + 0.3);
      cairo_fill(cr);
    }
  if (n <= 12) {
    const double vf = std::min(font, cell / 3.2);
    for (int64_t i = 0; i < n; ++i)
      for (int64_t j = 0; j < n; ++j) {
        const double t = (s[i * n + j] - lo) / (hi - lo);
        if (t > 0.6) cairo_set_source_rgb(cr, 0.1, 0.1, 0.1);
        else cairo_set_source_rgb(cr, 1, 1, 1);
        char buf[32];
        std::snprintf(buf, sizeof buf, "%.2f", s[i * n + j]);
        text(cr, buf, gx + (j + 0.5) * cell, gy + (i + 0.5) * cell + vf * 0.35, vf, Align::center);
      }
  }
  cairo_set_source_rgb(cr, 0.1, 0.1, 0.1);
  cairo_set_line_width(cr, 1);
  cairo_rectangle(cr, gx + 0.5, gy + 0.5, grid, grid);
  cairo_stroke(cr);

  // Row labels on the left, column indices below (every k-th when crowded).
  const int64_t every = std::max<int64_t>(1, static_cast<int64_t>(std::ceil(font * 1.2 / cell)));
  for (int64_t i = 0; i < n; i += every) {
    text(cr, row_labels[i], gx - 0.6 * font, gy + (i + 0.5) * cell + font * 0.35, font, Align::right);
    text(cr, std::to_string(i), gx + (i + 0.5) * cell, gy + grid + font * 1.4, font, Align::center);
  }

  // Colour bar with five ticks.
  const double bx = gx + grid + bar_gap;
  const int steps = 128;
  for (int k = 0; k < steps; ++k) {
    double r, g, b;
    viridis((k + 0.5) / steps, r, g, b);
    cairo_set_source_rgb(cr, r, g, b);
    const double y = gy + grid - (k + 1) * grid / steps;
    cairo_rectangle(cr, bx, y, bar_w, grid / steps + 0.5);
    cairo_fill(cr);
  }
  cairo_set_source_rgb(cr, 0.1, 0.1, 0.1);
  cairo_rectangle(cr, bx + 0.5, gy + 0.5, bar_w, grid);
  cairo_stroke(cr);
  const double span = hi - lo;
  for (int k = 0; k <= 4; ++k) {
    const double v = lo + span * k / 4;
    const double y = std::round(gy + grid - grid * k / 4) + 0.5;
    line(cr, bx + bar_w, y, bx + bar_w + 5, y);
    char buf[32];
    std::snprintf(buf, sizeof buf, span >= 10 ? "%.1f" : "%.2f", v);
    text(cr, buf, bx + bar_w + 7, y + font * 0.35, font);
  }

  text(cr, title, gx + grid / 2, top - font * 1.3, font * 1.25, Align::center);
  canvas.save_png(path);
}

}  // namespace ude2::render
