#include "render/scene.h"

#include <cairo.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <set>

#include "core/error.h"
#include "motion/fk.h"
#include "motion/parts.h"

namespace ude2::render {

namespace {

constexpr double kPi = 3.14159265358979323846;

Vec3 sub(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
Vec3 add(const Vec3& a, const Vec3& b) { return {a[0] + b[0], a[1] + b[1], a[2] + b[2]}; }
Vec3 scale(const Vec3& a, double s) { return {a[0] * s, a[1] * s, a[2] * s}; }
double dot(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
Vec3 cross(const Vec3& a, const Vec3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
Vec3 normalized(const Vec3& a) {
  const double n = std::sqrt(dot(a, a));
  return n > 0 ? scale(a, 1 / n) : a;
}

std::string lower(std::string s) {
  for (auto& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}
bool has(const std::string& s, const char* w) { return s.find(w) != std::string::npos; }

// -1 left, +1 right, 0 neither: "left_hip", "LeftArm", "UpperArm_L", "LHand".
int side_of(const std::string& name) {
  const std::string l = lower(name);
  if (has(l, "left")) return -1;
  if (has(l, "right")) return 1;
  const size_t n = name.size();
  if (n > 2 && (name[n - 2] == '_' || name[n - 2] == '.')) {
    if (name[n - 1] == 'L' || name[n - 1] == 'l') return -1;
    if (name[n - 1] == 'R' || name[n - 1] == 'r') return 1;
  }
  if (n > 1 && std::isupper(static_cast<unsigned char>(name[1]))) {
    if (name[0] == 'L') return -1;
    if (name[0] == 'R') return 1;
  }
  return 0;
}

// A body bone's radius in metres (for a 1.7 m body) from the name of the joint it ends at.
double body_radius(const std::string& child) {
  const std::string c = lower(child);
  if (has(c, "neck")) return 0.05;
  if (has(c, "spine") || has(c, "chest") || has(c, "torso") || has(c, "abdomen") || has(c, "pelvis") || has(c, "hips"))
    return 0.1;
  if (has(c, "collar") || has(c, "clavicle") || has(c, "shoulder")) return 0.05;
  if (has(c, "elbow") || has(c, "forearm") || has(c, "lowerarm")) return 0.045;
  if (has(c, "wrist") || has(c, "hand")) return 0.038;
  if (has(c, "knee") || has(c, "lowerleg") || has(c, "shin") || c == "leftleg" || c == "rightleg") return 0.062;
  if (has(c, "hip") || has(c, "upperleg") || has(c, "upleg") || has(c, "thigh")) return 0.07;
  if (has(c, "ankle") || has(c, "foot")) return 0.048;
  if (has(c, "toe")) return 0.04;
  if (has(c, "arm")) return 0.045;  // UpperArm: shoulder -> upper arm
  return 0.05;
}

struct Camera {
  Vec3 eye, right, up, forward;
  double focal, cx, cy;
  static constexpr double kNear = 0.05;

  Vec3 view(const Vec3& p) const {
    const Vec3 d = sub(p, eye);
    return {dot(d, right), dot(d, up), dot(d, forward)};
  }
  // Screen point of a view-space point (z > near).
  std::array<double, 2> screen(const Vec3& v) const { return {cx + focal * v[0] / v[2], cy - focal * v[1] / v[2]}; }
};

// The part of a convex polygon in front of the near plane (view space).
std::vector<Vec3> clip_near(const std::vector<Vec3>& poly) {
  std::vector<Vec3> out;
  for (size_t i = 0; i < poly.size(); ++i) {
    const Vec3& a = poly[i];
    const Vec3& b = poly[(i + 1) % poly.size()];
    const bool ina = a[2] > Camera::kNear, inb = b[2] > Camera::kNear;
    if (ina) out.push_back(a);
    if (ina != inb) {
      const double s = (Camera::kNear - a[2]) / (b[2] - a[2]);
      out.push_back(add(a, scale(sub(b, a), s)));
    }
  }
  return out;
}

void fill_polygon(cairo_t* cr, const Camera& cam, const std::vector<Vec3>& world) {
  std::vector<Vec3> v;
  for (const auto& p : world) v.push_back(cam.view(p));
  v = clip_near(v);
  if (v.size() < 3) return;
  for (size_t i = 0; i < v.size(); ++i) {
    const auto s = cam.screen(v[i]);
    if (i == 0) cairo_move_to(cr, s[0], s[1]);
    else cairo_line_to(cr, s[0], s[1]);
  }
  cairo_close_path(cr);
  cairo_fill(cr);
}

const std::array<double, 3> kSky = {0.78, 0.85, 0.93}, kHorizon = {0.93, 0.94, 0.95};

std::array<double, 3> fogged(const std::array<double, 3>& c, double depth) {
  const double f = std::clamp((depth - 4.0) / 18.0, 0.0, 0.85);
  return {c[0] + (kHorizon[0] - c[0]) * f, c[1] + (kHorizon[1] - c[1]) * f, c[2] + (kHorizon[2] - c[2]) * f};
}

// The outline of a capsule between screen points a and b with screen radii ra and rb.
void capsule_path(cairo_t* cr, const std::array<double, 2>& a, double ra, const std::array<double, 2>& b, double rb) {
  const double dx = b[0] - a[0], dy = b[1] - a[1], len = std::hypot(dx, dy);
  if (len < 1e-6) {
    cairo_new_sub_path(cr);
    cairo_arc(cr, a[0], a[1], std::max(ra, rb), 0, 2 * kPi);
    return;
  }
  const double nx = -dy / len, ny = dx / len, an = std::atan2(ny, nx);
  cairo_move_to(cr, a[0] + nx * ra, a[1] + ny * ra);
  cairo_line_to(cr, b[0] + nx * rb, b[1] + ny * rb);
  cairo_arc_negative(cr, b[0], b[1], rb, an, an - kPi);
  cairo_line_to(cr, a[0] - nx * ra, a[1] - ny * ra);
  cairo_arc_negative(cr, a[0], a[1], ra, an + kPi, an);
  cairo_close_path(cr);
}

}  // namespace

Actor::Actor(const MotionClip& clip, const CameraOptions& camera) : camera_(camera) {
  clip.validate("render");
  frames_ = clip.num_frames();
  if (frames_ == 0) throw UserError("render: cannot draw an empty clip");
  joints_ = clip.skeleton.num_joints();
  fps_ = clip.fps;
  const double unit = clip.skeleton.metres_per_unit;
  const auto pos = joint_positions(clip).to(torch::kFloat32).contiguous();
  positions_.assign(pos.data_ptr<float>(), pos.data_ptr<float>() + pos.numel());
  for (auto& v : positions_) v = static_cast<float>(v * unit);

  // The floor is the lowest point any joint reaches (a clip need not stand on y = 0), and the body's height the
  // median over frames of its vertical extent (rest offsets need not be a T-pose: Bandai-Namco's lie along x).
  const auto& sk = clip.skeleton;
  parents_ = sk.parents;
  double floor = 1e30;
  std::vector<double> extent(static_cast<size_t>(frames_));
  for (int64_t t = 0; t < frames_; ++t) {
    double lo = 1e30, hi = -1e30;
    for (int64_t j = 0; j < joints_; ++j) {
      const double y = positions_[(t * joints_ + j) * 3 + 1];
      lo = std::min(lo, y);
      hi = std::max(hi, y);
    }
    floor = std::min(floor, lo);
    extent[t] = hi - lo;
  }
  for (size_t i = 1; i < positions_.size(); i += 3) positions_[i] = static_cast<float>(positions_[i] - floor);
  std::nth_element(extent.begin(), extent.begin() + frames_ / 2, extent.end());
  const double median_extent = extent[static_cast<size_t>(frames_ / 2)];
  height_ = median_extent > 0.3 && median_extent < 3.0 ? median_extent : 1.7;
  const double s = height_ / 1.7;

  std::set<int64_t> hand;
  std::vector<int> hand_side(static_cast<size_t>(joints_), 0);
  for (const auto& part : default_parts(sk)) {
    if (part.name != "left_hand" && part.name != "right_hand") continue;
    for (const auto& name : part.joints) {
      const int64_t j = sk.index_of(name);
      if (j < 0) continue;
      hand.insert(j);
      hand_side[j] = part.name == "left_hand" ? -1 : 1;
    }
  }
  for (int64_t j = 0; j < joints_; ++j)
    if (lower(sk.joints[j]) == "head") head_ = j;
  head_radius_ = 0.1 * s;

  const std::array<double, 3> torso = {0.60, 0.63, 0.68}, left = {0.30, 0.50, 0.86}, right = {0.86, 0.36, 0.30},
                              left_hand = {0.38, 0.72, 0.96}, right_hand = {0.97, 0.62, 0.34};
  // A root called "root" (Bandai-Namco's joint_Root, a ground reference under the hips) is not a body segment.
  const bool reference_root = has(lower(sk.joints[0]), "root");
  const auto off = sk.offsets.to(torch::kDouble).contiguous();
  const double* o = off.data_ptr<double>();
  for (int64_t j = 1; j < joints_; ++j) {
    const int64_t p = sk.parents[j];
    if (p == 0 && reference_root) continue;
    if (std::hypot(o[j * 3], o[j * 3 + 1], o[j * 3 + 2]) * unit < 1e-3 * s && !clip.joint_offsets.defined())
      continue;  // zero length
    const std::string name = lower(sk.joints[j]);
    if (has(name, "eye") || has(name, "jaw")) continue;  // inside the head sphere
    if (p == head_) continue;
    Bone b{p, j, 0, torso};
    const bool finger = hand.count(j) || (hand.count(p) && sk.is_end_site(j));
    if (finger) {
      const int hs = hand_side[hand.count(j) ? j : p];
      b.radius = (has(name, "thumb") ? 0.011 : 0.009) * s;
      b.rgb = hs < 0 ? left_hand : right_hand;
    } else {
      const std::string ends_at = sk.is_end_site(j) ? sk.joints[p] : sk.joints[j];
      b.radius = (sk.is_end_site(j) ? (has(lower(ends_at), "hand") ? 0.035 : 0.032) : body_radius(ends_at)) * s;
      const int side = side_of(sk.is_end_site(j) ? sk.joints[p] : sk.joints[j]);
      b.rgb = side < 0 ? left : side > 0 ? right : torso;
    }
    bones_.push_back(b);
  }
  for (int64_t j = 0; j < joints_; ++j) {
    const std::string name = lower(sk.joints[j]);
    if (!sk.is_end_site(j) && !hand.count(j) && (has(name, "ankle") || has(name, "foot") || has(name, "toe")))
      feet_.push_back(j);
  }

  // The followed point: the root on the floor, smoothed forwards and backwards (no lag), at half the height.
  std::vector<Vec3> root(static_cast<size_t>(frames_));
  for (int64_t t = 0; t < frames_; ++t) root[t] = {joint(t, 0)[0], 0, joint(t, 0)[2]};
  const double a = std::clamp(camera_.follow, 0.0, 1.0);
  std::vector<Vec3> fwd = root;
  for (int64_t t = 1; t < frames_; ++t) fwd[t] = add(fwd[t - 1], scale(sub(root[t], fwd[t - 1]), a));
  std::vector<Vec3> both = fwd;
  for (int64_t t = frames_ - 2; t >= 0; --t) both[t] = add(both[t + 1], scale(sub(fwd[t], both[t + 1]), a));
  if (a <= 0) both.assign(static_cast<size_t>(frames_), root[0]);
  look_at_.resize(static_cast<size_t>(frames_));
  for (int64_t t = 0; t < frames_; ++t) look_at_[t] = {both[t][0], 0.5 * height_, both[t][2]};
}

Vec3 Actor::joint(int64_t t, int64_t j) const {
  const float* p = positions_.data() + (t * joints_ + j) * 3;
  return {p[0], p[1], p[2]};
}

void Actor::draw(cairo_t* cr, int64_t t, double x, double y, double w, double h) const {
  t = std::clamp<int64_t>(t, 0, frames_ - 1);
  cairo_save(cr);
  cairo_rectangle(cr, x, y, w, h);
  cairo_clip(cr);

  const double s = height_ / 1.7;
  const double az = camera_.azimuth_deg * kPi / 180, el = camera_.elevation_deg * kPi / 180;
  Camera cam;
  const Vec3 target = look_at(t);
  cam.eye = add(target, scale(Vec3{std::cos(el) * std::sin(az), std::sin(el), std::cos(el) * std::cos(az)},
                              camera_.distance * s));
  cam.forward = normalized(sub(target, cam.eye));
  cam.right = normalized(cross(cam.forward, {0, 1, 0}));
  cam.up = cross(cam.right, cam.forward);
  cam.focal = 0.5 * h / std::tan(0.5 * camera_.fov_deg * kPi / 180);
  cam.cx = x + 0.5 * w;
  cam.cy = y + 0.5 * h;

  // Sky.
  cairo_pattern_t* sky = cairo_pattern_create_linear(0, y, 0, y + h);
  cairo_pattern_add_color_stop_rgb(sky, 0, kSky[0], kSky[1], kSky[2]);
  cairo_pattern_add_color_stop_rgb(sky, 0.6, kHorizon[0], kHorizon[1], kHorizon[2]);
  cairo_set_source(cr, sky);
  cairo_paint(cr);
  cairo_pattern_destroy(sky);

  // Floor: one far plane, then 1 m tiles around the look-at point, fogged with distance.
  const double cx0 = std::floor(target[0]), cz0 = std::floor(target[2]);
  const auto far = fogged({0.74, 0.75, 0.74}, 30);
  cairo_set_source_rgb(cr, far[0], far[1], far[2]);
  fill_polygon(cr, cam,
               {{cx0 - 80, 0, cz0 - 80}, {cx0 + 80, 0, cz0 - 80}, {cx0 + 80, 0, cz0 + 80}, {cx0 - 80, 0, cz0 + 80}});
  const int reach = 9;
  for (int i = -reach; i < reach; ++i) {
    for (int k = -reach; k < reach; ++k) {
      const double x0 = cx0 + i, z0 = cz0 + k;
      const bool dark = (static_cast<int64_t>(std::floor(x0)) + static_cast<int64_t>(std::floor(z0))) % 2 != 0;
      const double depth = cam.view({x0 + 0.5, 0, z0 + 0.5})[2];
      const auto c =
          fogged(dark ? std::array<double, 3>{0.66, 0.68, 0.68} : std::array<double, 3>{0.80, 0.81, 0.80}, depth);
      cairo_set_source_rgb(cr, c[0], c[1], c[2]);
      fill_polygon(cr, cam, {{x0, 0, z0}, {x0 + 1, 0, z0}, {x0 + 1, 0, z0 + 1}, {x0, 0, z0 + 1}});
    }
  }

  // Shadows: the bones projected onto the floor along a light from above, drawn opaque in a group and laid down
  // once with alpha, so that overlaps do not darken.
  const Vec3 light = normalized({0.25, 1.0, 0.15});
  auto on_floor = [&](const Vec3& p) { return sub(p, scale(light, std::max(0.0, p[1]) / light[1])); };
  cairo_push_group(cr);
  cairo_set_source_rgb(cr, 0.1, 0.1, 0.12);
  cairo_set_line_cap(cr, CAIRO_LINE_CAP_ROUND);
  for (const auto& b : bones_) {
    const Vec3 va = cam.view(on_floor(joint(t, b.parent))), vb = cam.view(on_floor(joint(t, b.child)));
    if (va[2] <= Camera::kNear || vb[2] <= Camera::kNear) continue;
    const auto sa = cam.screen(va), sb = cam.screen(vb);
    cairo_set_line_width(cr, 2 * b.radius * cam.focal / (0.5 * (va[2] + vb[2])));
    cairo_move_to(cr, sa[0], sa[1]);
    cairo_line_to(cr, sb[0], sb[1]);
    cairo_stroke(cr);
  }
  if (head_ >= 0) {
    const Vec3 vh = cam.view(on_floor(joint(t, head_)));
    if (vh[2] > Camera::kNear) {
      const auto sh = cam.screen(vh);
      cairo_save(cr);
      cairo_translate(cr, sh[0], sh[1]);
      cairo_scale(cr, 1.0, 0.45);
      cairo_arc(cr, 0, 0, head_radius_ * cam.focal / vh[2], 0, 2 * kPi);
      cairo_restore(cr);
      cairo_fill(cr);
    }
  }
  cairo_pop_group_to_source(cr);
  cairo_paint_with_alpha(cr, 0.3);

  // Contact cues: a ring on the floor under a foot joint that is low and nearly still.
  cairo_set_source_rgba(cr, 1.0, 0.55, 0.1, 0.9);
  cairo_set_line_width(cr, std::max(1.5, h / 300));
  for (int64_t j : feet_) {
    const Vec3 p = joint(t, j);
    const int64_t ta = std::max<int64_t>(0, t - 1), tb = std::min(frames_ - 1, t + 1);
    const Vec3 d = sub(joint(tb, j), joint(ta, j));
    const double speed = tb > ta ? std::hypot(d[0], d[2]) * fps_ / static_cast<double>(tb - ta) : 0.0;
    if (p[1] > 0.06 * s || speed > 0.35) continue;
    std::vector<Vec3> ring;
    for (int k = 0; k < 20; ++k)
      ring.push_back(cam.view({p[0] + 0.09 * s * std::cos(k * kPi / 10), 0, p[2] + 0.09 * s * std::sin(k * kPi / 10)}));
    if (std::any_of(ring.begin(), ring.end(), [](const Vec3& v) { return v[2] <= Camera::kNear; })) continue;
    for (size_t k = 0; k < ring.size(); ++k) {
      const auto q = cam.screen(ring[k]);
      if (k == 0) cairo_move_to(cr, q[0], q[1]);
      else cairo_line_to(cr, q[0], q[1]);
    }
    cairo_close_path(cr);
    cairo_stroke(cr);
  }

  // The figure: capsules and the head, far to near (painter's order), shaded across their axis by a light from
  // the upper left of the screen.
  struct Item {
    double depth;
    int bone;  // -1: the head
  };
  std::vector<Item> items;
  for (size_t i = 0; i < bones_.size(); ++i) {
    const Vec3 mid = scale(add(joint(t, bones_[i].parent), joint(t, bones_[i].child)), 0.5);
    items.push_back({cam.view(mid)[2], static_cast<int>(i)});
  }
  Vec3 head_centre{};
  if (head_ >= 0) {
    const int64_t neck = parents_[static_cast<size_t>(head_)];
    const Vec3 up = neck >= 0 ? normalized(sub(joint(t, head_), joint(t, neck))) : Vec3{0, 1, 0};
    head_centre = add(joint(t, head_), scale(up, 0.8 * head_radius_));
    items.push_back({cam.view(head_centre)[2], -1});
  }
  std::sort(items.begin(), items.end(), [](const Item& a, const Item& b) { return a.depth > b.depth; });
  const double lx = -0.45, ly = -0.89;  // screen light direction (y down)
  for (const auto& it : items) {
    if (it.bone < 0) {
      const Vec3 v = cam.view(head_centre);
      if (v[2] <= Camera::kNear) continue;
      const auto c = cam.screen(v);
      const double r = head_radius_ * cam.focal / v[2];
      cairo_pattern_t* g =
          cairo_pattern_create_radial(c[0] + lx * 0.4 * r, c[1] + ly * 0.4 * r, 0.1 * r, c[0], c[1], r);
      cairo_pattern_add_color_stop_rgb(g, 0, 0.98, 0.90, 0.80);
      cairo_pattern_add_color_stop_rgb(g, 1, 0.58, 0.48, 0.40);
      cairo_arc(cr, c[0], c[1], r, 0, 2 * kPi);
      cairo_set_source(cr, g);
      cairo_fill_preserve(cr);
      cairo_pattern_destroy(g);
      cairo_set_source_rgba(cr, 0.25, 0.2, 0.15, 0.6);
      cairo_set_line_width(cr, 0.8);
      cairo_stroke(cr);
      continue;
    }
    const Bone& b = bones_[static_cast<size_t>(it.bone)];
    const Vec3 va = cam.view(joint(t, b.parent)), vb = cam.view(joint(t, b.child));
    if (va[2] <= Camera::kNear || vb[2] <= Camera::kNear) continue;
    const auto sa = cam.screen(va), sb = cam.screen(vb);
    const double ra = b.radius * cam.focal / va[2], rb = b.radius * cam.focal / vb[2];
    capsule_path(cr, sa, ra, sb, rb);
    const double dx = sb[0] - sa[0], dy = sb[1] - sa[1], len = std::hypot(dx, dy);
    double nx = len > 1e-6 ? -dy / len : 0, ny = len > 1e-6 ? dx / len : 1;
    if (nx * lx + ny * ly < 0) nx = -nx, ny = -ny;  // n points to the lit side
    const double mx = 0.5 * (sa[0] + sb[0]), my = 0.5 * (sa[1] + sb[1]), r = std::max(ra, rb);
    cairo_pattern_t* g = cairo_pattern_create_linear(mx + nx * r, my + ny * r, mx - nx * r, my - ny * r);
    auto stop = [&](double at, double k) {
      cairo_pattern_add_color_stop_rgb(g, at, std::min(1.0, b.rgb[0] * k), std::min(1.0, b.rgb[1] * k),
                                       std::min(1.0, b.rgb[2] * k));
    };
    stop(0.0, 1.05);
    stop(0.25, 1.25);
    stop(0.6, 0.9);
    stop(1.0, 0.5);
    cairo_set_source(cr, g);
    cairo_fill_preserve(cr);
    cairo_pattern_destroy(g);
    cairo_set_source_rgba(cr, b.rgb[0] * 0.35, b.rgb[1] * 0.35, b.rgb[2] * 0.35, 0.7);
    cairo_set_line_width(cr, r > 3 ? 0.8 : 0.4);
    cairo_stroke(cr);
  }
  cairo_restore(cr);
}

namespace {

// `s` cut into at most `lines` lines of at most `width` pixels at word boundaries; an ellipsis ends a cut text.
std::vector<std::string> wrap(cairo_t* cr, const std::string& s, double width, int lines) {
  std::vector<std::string> words, out;
  std::string word;
  for (char c : s) {
    if (std::isspace(static_cast<unsigned char>(c))) {
      if (!word.empty()) words.push_back(word), word.clear();
    } else {
      word += c;
    }
  }
  if (!word.empty()) words.push_back(word);
  auto fits = [&](const std::string& line) {
    cairo_text_extents_t e;
    cairo_text_extents(cr, line.c_str(), &e);
    return e.x_advance <= width;
  };
  std::string line;
  size_t i = 0;
  for (; i < words.size(); ++i) {
    const std::string next = line.empty() ? words[i] : line + " " + words[i];
    if (fits(next) || line.empty()) {
      line = next;
      continue;
    }
    out.push_back(line);
    line = words[i];
    if (static_cast<int>(out.size()) == lines) break;
  }
  if (static_cast<int>(out.size()) < lines && !line.empty()) {
    out.push_back(line);
    line.clear();
  }
  if (i < words.size() || !line.empty()) {  // cut: end the last line with an ellipsis that fits
    std::string& last = out.back();
    while (!last.empty() && !fits(last + "...")) last.pop_back();
    last += "...";
  }
  return out;
}

void backed_text(cairo_t* cr, const std::string& s, double x, double y, double size, bool bold) {
  cairo_select_font_face(cr, "sans", CAIRO_FONT_SLANT_NORMAL, bold ? CAIRO_FONT_WEIGHT_BOLD : CAIRO_FONT_WEIGHT_NORMAL);
  cairo_set_font_size(cr, size);
  cairo_text_extents_t e;
  cairo_text_extents(cr, s.c_str(), &e);
  cairo_set_source_rgba(cr, 1, 1, 1, 0.65);
  cairo_rectangle(cr, x - 0.25 * size, y - 1.05 * size, e.x_advance + 0.5 * size, 1.4 * size);
  cairo_fill(cr);
  cairo_set_source_rgb(cr, 0.1, 0.1, 0.12);
  cairo_move_to(cr, x, y);
  cairo_show_text(cr, s.c_str());
}

}  // namespace

void draw_overlay(cairo_t* cr, double x, double y, double w, double h, const std::string& label,
                  const std::string& caption, double seconds, double total_seconds) {
  cairo_save(cr);
  cairo_rectangle(cr, x, y, w, h);
  cairo_clip(cr);
  const double size = std::max(9.0, h / 28), margin = 0.6 * size;
  double line_y = y + margin + size;
  if (!label.empty()) {
    backed_text(cr, label, x + margin, line_y, 1.15 * size, true);
    line_y += 1.5 * size;
  }
  if (!caption.empty()) {
    cairo_select_font_face(cr, "sans", CAIRO_FONT_SLANT_NORMAL, CAIRO_FONT_WEIGHT_NORMAL);
    cairo_set_font_size(cr, size);
    for (const auto& line : wrap(cr, caption, w - 2 * margin - 0.5 * size, 2)) {
      backed_text(cr, line, x + margin, line_y, size, false);
      line_y += 1.4 * size;
    }
  }
  char clock[64];
  std::snprintf(clock, sizeof clock, "t = %.2f s / %.2f s", seconds, total_seconds);
  backed_text(cr, clock, x + margin, y + h - margin, size, false);
  cairo_restore(cr);
}

}  // namespace ude2::render
