// Synthetic RGB-D episodes: a small ray-cast scene per episode (formats/include/pmp/formats/
// synthetic.hpp). Everything derives from (options, episode index) through one local
// pmp::Rng and a stateless pixel hash, so episodes are reproducible and independent.
#include "pmp/formats/synthetic.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <set>
#include <string_view>

#include "pmp/core/random.hpp"

namespace pmp::formats {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kFovY = 60.0 * kPi / 180.0;  ///< radians, every camera
constexpr double kMaxDepth = 3.0;             ///< metres; farther hits are stored as invalid (0)
constexpr int64_t kStartNs = 1'700'000'000'000'000'000;  ///< timestamp of episode 0, step 0
constexpr int64_t kEpisodeNs = 100'000'000'000;          ///< 100 s between episode starts
constexpr int64_t kStepNs = 100'000'000;                 ///< 10 Hz
constexpr int kJoints = 7;
constexpr int kActionDims = kJoints + 1;  ///< joints + gripper
constexpr int kEmbeddingDims = 16;

// --- Small vector maths -----------------------------------------------------------------------

struct Vec3 {
  double x = 0, y = 0, z = 0;
};
Vec3 operator+(Vec3 a, Vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
Vec3 operator-(Vec3 a, Vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
Vec3 operator*(Vec3 a, double s) { return {a.x * s, a.y * s, a.z * s}; }
double dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
Vec3 cross(Vec3 a, Vec3 b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
Vec3 normalize(Vec3 a) {
  const double n = std::sqrt(dot(a, a));
  return n > 0 ? a * (1.0 / n) : a;
}

// --- The scene --------------------------------------------------------------------------------

struct Colour {
  const char* name;
  Vec3 rgb;  ///< linear 0..1
};
constexpr Colour kPalette[] = {
    {"red", {0.85, 0.12, 0.10}},    {"green", {0.15, 0.70, 0.20}},  {"blue", {0.12, 0.28, 0.85}},
    {"yellow", {0.92, 0.80, 0.12}}, {"orange", {0.95, 0.50, 0.08}}, {"purple", {0.55, 0.22, 0.70}},
    {"cyan", {0.12, 0.75, 0.80}},   {"white", {0.92, 0.92, 0.90}},
};
constexpr size_t kPaletteSize = sizeof kPalette / sizeof kPalette[0];

enum class Shape { kSphere, kBox };

struct Object {
  Shape shape = Shape::kSphere;
  Vec3 center;        ///< metres, world
  Vec3 half;          ///< box half extents, metres
  double radius = 0;  ///< sphere radius, metres
  Vec3 colour;
  std::string colour_name;

  std::string noun() const { return colour_name + (shape == Shape::kSphere ? " sphere" : " box"); }
  double footprint() const { return shape == Shape::kSphere ? radius : std::max(half.x, half.y); }
};

struct Scene {
  std::vector<Object> objects;  ///< at rest; objects[moving] follows the path below
  size_t moving = 0;
  Vec3 goal;        ///< where the moving object ends, on the table
  double lift = 0;  ///< peak height of the path above its resting height, metres
  Vec3 checker_a, checker_b;
  double checker_size = 0.1;  ///< metres per square
  double gripper_angle = 0;   ///< radians; start of the wrist camera's orbit
  std::array<double, kJoints> amplitude{}, cycles{}, phase{};
  Vec3 light;  ///< unit vector towards the light
};

Scene make_scene(const SyntheticOptions& options, int index) {
  pmp::Rng rng(splitmix64(options.seed ^ splitmix64(static_cast<uint64_t>(index) + 1)));
  Scene scene;
  const size_t count = 2 + rng.below(3);  // 2..4 objects

  // Distinct palette colours: a partial Fisher-Yates shuffle of palette indices.
  std::array<size_t, kPaletteSize> order{};
  for (size_t i = 0; i < kPaletteSize; ++i) order[i] = i;
  for (size_t i = 0; i < count; ++i) std::swap(order[i], order[i + rng.below(kPaletteSize - i)]);

  for (size_t i = 0; i < count; ++i) {
    Object o;
    o.shape = rng.uniform(0, 1) < 0.5 ? Shape::kSphere : Shape::kBox;
    const Colour& c = kPalette[order[i]];
    o.colour_name = c.name;
    const double jitter = rng.uniform(-0.04, 0.04);  // same hue, slightly different shade
    o.colour = {std::clamp(c.rgb.x + jitter, 0.0, 1.0), std::clamp(c.rgb.y + jitter, 0.0, 1.0),
                std::clamp(c.rgb.z + jitter, 0.0, 1.0)};
    if (o.shape == Shape::kSphere) {
      o.radius = rng.uniform(0.03, 0.065);
    } else {
      o.half = {rng.uniform(0.025, 0.06), rng.uniform(0.025, 0.06), rng.uniform(0.02, 0.06)};
    }
    const double rest_z = o.shape == Shape::kSphere ? o.radius : o.half.z;
    // Rejection sampling keeps objects apart; the last try is kept if none fits.
    for (int attempt = 0; attempt < 32; ++attempt) {
      o.center = {rng.uniform(-0.25, 0.25), rng.uniform(-0.2, 0.2), rest_z};
      bool clear = true;
      for (const auto& other : scene.objects) {
        const Vec3 d = o.center - other.center;
        if (std::hypot(d.x, d.y) < o.footprint() + other.footprint() + 0.03) clear = false;
      }
      if (clear) break;
    }
    scene.objects.push_back(o);
  }
  scene.moving = rng.below(count);
  const Object& m = scene.objects[scene.moving];
  scene.goal = {rng.uniform(-0.25, 0.25), rng.uniform(-0.2, 0.2), m.center.z};
  scene.lift = rng.uniform(0.08, 0.18);

  const double wood = rng.uniform(-0.05, 0.05);
  scene.checker_a = {0.55 + wood, 0.45 + wood, 0.35 + wood};
  scene.checker_b = {0.72 + wood, 0.62 + wood, 0.50 + wood};
  scene.checker_size = rng.uniform(0.05, 0.12);
  scene.gripper_angle = rng.uniform(0, 2 * kPi);
  for (int j = 0; j < kJoints; ++j) {
    scene.amplitude[j] = rng.uniform(0.2, 1.2);
    scene.cycles[j] = rng.uniform(0.3, 1.5);
    scene.phase[j] = rng.uniform(0, 2 * kPi);
  }
  scene.light = normalize({rng.uniform(-0.5, 0.5), rng.uniform(-0.6, -0.2), 1.0});
  return scene;
}

/// Position of the moving object at episode progress s in [0, 1]: a smoothstep from its rest
/// place to the goal with a sine-shaped lift, so velocity is zero at both ends.
Vec3 moving_position(const Scene& scene, double s) {
  const Object& m = scene.objects[scene.moving];
  const double w = s * s * (3 - 2 * s);
  Vec3 p = m.center + (scene.goal - m.center) * w;
  p.z = m.center.z + scene.lift * std::sin(kPi * s);
  return p;
}

// --- Cameras ----------------------------------------------------------------------------------

/// Camera-to-world rigid transform; the columns of `r` are the camera's x, y, z axes in world
/// coordinates (OpenCV: x right, y down, z forward), `t` its centre.
struct Pose {
  std::array<std::array<double, 3>, 3> r{};
  Vec3 t;

  Vec3 rotate(Vec3 v) const {
    return {r[0][0] * v.x + r[0][1] * v.y + r[0][2] * v.z,
            r[1][0] * v.x + r[1][1] * v.y + r[1][2] * v.z,
            r[2][0] * v.x + r[2][1] * v.y + r[2][2] * v.z};
  }
};

Pose look_at(Vec3 eye, Vec3 target) {
  const Vec3 z = normalize(target - eye);
  Vec3 up{0, 0, 1};
  if (std::abs(dot(z, up)) > 0.999) up = {0, 1, 0};  // looking straight down: any horizontal up
  const Vec3 x = normalize(cross(z, up));            // right in the image
  const Vec3 y = cross(z, x);                        // down in the image
  Pose p;
  p.r = {{{x.x, y.x, z.x}, {x.y, y.y, z.y}, {x.z, y.z, z.z}}};
  p.t = eye;
  return p;
}

/// Pose of camera `cam` (index into options.cameras) at episode progress s.
Pose camera_pose(const Scene& scene, const SyntheticOptions& options, size_t cam, double s) {
  const std::string& name = options.cameras[cam];
  if (name == "static") return look_at({0.0, -0.55, 0.85}, {0.0, 0.0, 0.0});  // ~1 m away
  if (name == "gripper") {
    // A wrist camera: rides above the manipulated object and turns slowly around it.
    const Vec3 object = moving_position(scene, s);
    const double a = scene.gripper_angle + 0.8 * s;
    return look_at(object + Vec3{0.12 * std::cos(a), 0.12 * std::sin(a), 0.3}, object);
  }
  const double a =
      kPi / 6 + 2 * kPi * static_cast<double>(cam) / static_cast<double>(options.cameras.size());
  return look_at({0.8 * std::cos(a), 0.8 * std::sin(a), 0.5}, {0.0, 0.0, 0.05});
}

Intrinsics make_intrinsics(int width, int height) {
  Intrinsics k;
  k.fx = k.fy = 0.5 * height / std::tan(kFovY / 2);
  k.cx = width / 2.0;
  k.cy = height / 2.0;
  k.width = width;
  k.height = height;
  k.distortion_model = "none";
  k.convention = "opencv";
  return k;
}

// --- Ray casting ------------------------------------------------------------------------------

struct Hit {
  double t = std::numeric_limits<double>::infinity();  ///< along the ray; = planar depth
  Vec3 normal;
  Vec3 colour;
};

void hit_sphere(const Object& o, Vec3 origin, Vec3 dir, Hit& best) {
  const Vec3 oc = origin - o.center;
  const double a = dot(dir, dir), b = dot(dir, oc), c = dot(oc, oc) - o.radius * o.radius;
  const double disc = b * b - a * c;
  if (disc < 0) return;
  const double t = (-b - std::sqrt(disc)) / a;  // nearer root; the camera is never inside
  if (t <= 0 || t >= best.t) return;
  best.t = t;
  best.normal = normalize(origin + dir * t - o.center);
  best.colour = o.colour;
}

void hit_box(const Object& o, Vec3 origin, Vec3 dir, Hit& best) {
  const double lo[3] = {o.center.x - o.half.x, o.center.y - o.half.y, o.center.z - o.half.z};
  const double hi[3] = {o.center.x + o.half.x, o.center.y + o.half.y, o.center.z + o.half.z};
  const double org[3] = {origin.x, origin.y, origin.z};
  const double d[3] = {dir.x, dir.y, dir.z};
  double t_near = -std::numeric_limits<double>::infinity();
  double t_far = std::numeric_limits<double>::infinity();
  int axis = 0;
  double sign = 1;
  for (int i = 0; i < 3; ++i) {
    if (std::abs(d[i]) < 1e-12) {  // parallel to this slab: inside it or missed
      if (org[i] < lo[i] || org[i] > hi[i]) return;
      continue;
    }
    double t0 = (lo[i] - org[i]) / d[i], t1 = (hi[i] - org[i]) / d[i];
    double s = -1;  // entering through the low face: normal points to -axis
    if (t0 > t1) {
      std::swap(t0, t1);
      s = 1;
    }
    if (t0 > t_near) {
      t_near = t0;
      axis = i;
      sign = s;
    }
    t_far = std::min(t_far, t1);
  }
  if (t_near > t_far || t_near <= 0 || t_near >= best.t) return;
  best.t = t_near;
  best.normal = {axis == 0 ? sign : 0.0, axis == 1 ? sign : 0.0, axis == 2 ? sign : 0.0};
  best.colour = o.colour;
}

/// Renders one camera at one step. `noise_key` makes the pixel noise differ per frame.
void render_frame(const Scene& scene, const std::vector<Object>& objects, const Pose& pose,
                  const Intrinsics& k, uint64_t noise_key, uint8_t* rgb, float* depth,
                  float* pointmap, uint8_t* valid) {
  const Vec3 sky{0.62, 0.72, 0.86};
  for (int v = 0; v < k.height; ++v) {
    for (int u = 0; u < k.width; ++u) {
      const size_t px =
          static_cast<size_t>(v) * static_cast<size_t>(k.width) + static_cast<size_t>(u);
      // Camera-frame direction with z = 1, so the ray parameter t is the planar depth.
      const Vec3 dir = pose.rotate({(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0});
      Hit hit;
      if (dir.z < 0 && pose.t.z > 0) {  // ground plane z = 0
        const double t = -pose.t.z / dir.z;
        const Vec3 p = pose.t + dir * t;
        const auto cell = static_cast<int64_t>(std::floor(p.x / scene.checker_size)) +
                          static_cast<int64_t>(std::floor(p.y / scene.checker_size));
        hit.t = t;
        hit.normal = {0, 0, 1};
        hit.colour = (cell & 1) ? scene.checker_a : scene.checker_b;
      }
      for (const auto& o : objects) {
        if (o.shape == Shape::kSphere) {
          hit_sphere(o, pose.t, dir, hit);
        } else {
          hit_box(o, pose.t, dir, hit);
        }
      }
      const bool any = std::isfinite(hit.t);
      Vec3 colour = sky * (1.0 - 0.3 * v / std::max(1, k.height));
      if (any) colour = hit.colour * (0.3 + 0.7 * std::max(0.0, dot(hit.normal, scene.light)));
      const uint64_t h = splitmix64(noise_key ^ (px * 0x9E3779B97F4A7C15ull));
      const double c[3] = {colour.x, colour.y, colour.z};
      for (int ch = 0; ch < 3; ++ch) {
        const int noise = static_cast<int>((h >> (16 * ch)) % 7) - 3;  // -3..3 levels
        const long value = std::lround(255.0 * c[ch]) + noise;
        rgb[3 * px + static_cast<size_t>(ch)] = static_cast<uint8_t>(std::clamp(value, 0L, 255L));
      }
      const bool ok = any && hit.t <= kMaxDepth;
      const float z = ok ? static_cast<float>(hit.t) : 0.0f;
      depth[px] = z;
      if (pointmap == nullptr) continue;
      valid[px] = ok ? 1 : 0;
      if (!ok) {
        pointmap[3 * px] = pointmap[3 * px + 1] = pointmap[3 * px + 2] = 0.0f;
        continue;
      }
      // From the stored (float) depth, so the point map agrees with the depth stream exactly.
      const double zd = z;
      const Vec3 pc{(u - k.cx) * zd / k.fx, (v - k.cy) * zd / k.fy, zd};
      const Vec3 pw = pose.rotate(pc) + pose.t;
      pointmap[3 * px] = static_cast<float>(pw.x);
      pointmap[3 * px + 1] = static_cast<float>(pw.y);
      pointmap[3 * px + 2] = static_cast<float>(pw.z);
    }
  }
}

// --- Language and actions ---------------------------------------------------------------------

/// A deterministic unit vector from the text, standing in for a sentence embedding: equal
/// texts get equal embeddings.
std::vector<float> text_embedding(const std::string& text) {
  std::vector<float> e(kEmbeddingDims);
  uint64_t h = hash_text(text);
  double norm = 0;
  for (auto& x : e) {
    h = splitmix64(h);
    x = static_cast<float>(static_cast<double>(h >> 11) * 0x1.0p-53 * 2.0 - 1.0);
    norm += double(x) * x;
  }
  const auto scale = static_cast<float>(1.0 / std::sqrt(std::max(norm, 1e-12)));
  for (auto& x : e) x *= scale;
  return e;
}

std::vector<LanguageSegment> make_language(const Scene& scene, int64_t steps) {
  const Object& m = scene.objects[scene.moving];
  const Object& other = scene.objects[(scene.moving + 1) % scene.objects.size()];
  LanguageSegment pick{0, steps / 2, "pick up the " + m.noun(), "pick_up", {}};
  LanguageSegment place{steps / 2,
                        steps,
                        "place the " + m.noun() + " next to the " + other.noun(),
                        "place_next_to",
                        {}};
  pick.embedding = text_embedding(pick.text);
  place.embedding = text_embedding(place.text);
  return {pick, place};
}

Array make_array(DType dtype, std::vector<int64_t> shape) {
  Array a;
  a.dtype = dtype;
  a.shape = std::move(shape);
  a.bytes.assign(static_cast<size_t>(a.elements()) * dtype_size(dtype), 0);
  return a;
}

std::string key_of(const SyntheticOptions& options, int index) {
  return "synthetic-" + std::to_string(options.seed) + "-" + std::to_string(index);
}

Status check_options(const SyntheticOptions& o) {
  auto bad = [](const std::string& why) {
    return make_error(StatusCode::kInvalidArgument, "synthetic options: " + why);
  };
  if (o.episodes < 0) return bad("episodes must be >= 0");
  if (o.steps < 1) return bad("steps must be >= 1");
  if (o.width < 1 || o.height < 1 || o.width > 8192 || o.height > 8192)
    return bad("image size must be 1..8192 pixels on each side");
  if (o.cameras.empty()) return bad("at least one camera is needed");
  std::set<std::string> seen;
  for (const auto& c : o.cameras) {
    if (c.empty() || c.find('/') != std::string::npos)
      return bad("camera name '" + c + "' must be non-empty and hold no '/'");
    if (!seen.insert(c).second) return bad("camera '" + c + "' is listed twice");
  }
  return OkStatus();
}

}  // namespace

std::vector<StreamSpec> synthetic_stream_specs(const SyntheticOptions& options) {
  const int64_t h = options.height, w = options.width;
  auto spec = [](std::string name, DType dtype, std::vector<int64_t> shape, Codec codec,
                 Filter filter, nlohmann::json attrs) {
    StreamSpec s;
    s.name = std::move(name);
    s.dtype = dtype;
    s.shape = std::move(shape);
    s.codec = codec;
    s.level = 3;
    s.filter = filter;
    s.attrs = std::move(attrs);
    return s;
  };
  const auto none = nlohmann::json::object();
  std::vector<StreamSpec> specs;
  for (const auto& cam : options.cameras) {
    specs.push_back(spec("rgb/" + cam, DType::kUInt8, {h, w, 3}, Codec::kPng, Filter::kNone, none));
    specs.push_back(spec("depth/" + cam, DType::kFloat32, {h, w}, Codec::kZstd, Filter::kShuffle,
                         {{"unit", "m"}}));
    if (options.pointmaps) {
      specs.push_back(spec("pointmap/" + cam, DType::kFloat32, {h, w, 3}, Codec::kZstd,
                           Filter::kShuffle, {{"unit", "m"}, {"frame", "world"}}));
      specs.push_back(
          spec("pointmap_valid/" + cam, DType::kUInt8, {h, w}, Codec::kZstd, Filter::kNone, none));
    }
    specs.push_back(spec("extrinsics/" + cam, DType::kFloat64, {4, 4}, Codec::kZstd, Filter::kNone,
                         {{"frame", "camera_to_world"}, {"unit", "m"}}));
  }
  specs.push_back(
      spec("actions", DType::kFloat32, {kActionDims}, Codec::kZstd, Filter::kNone, none));
  specs.push_back(spec("state", DType::kFloat32, {kActionDims}, Codec::kZstd, Filter::kNone, none));
  specs.push_back(
      spec("timestamp", DType::kInt64, {}, Codec::kZstd, Filter::kDelta, {{"unit", "ns"}}));
  return specs;
}

SyntheticEpisode make_synthetic_episode(const SyntheticOptions& options, int index) {
  const Scene scene = make_scene(options, index);
  const int64_t steps = options.steps + index % 3;
  const int64_t h = options.height, w = options.width;
  const Intrinsics k = make_intrinsics(options.width, options.height);

  SyntheticEpisode ep;
  ep.key = key_of(options, index);
  ep.metadata = {{"source", "synthetic"},
                 {"seed", options.seed},
                 {"success", true},
                 {"robot", "synthetic-arm"}};
  ep.language = make_language(scene, steps);

  std::vector<Object> objects = scene.objects;
  for (size_t cam = 0; cam < options.cameras.size(); ++cam) {
    const std::string& name = options.cameras[cam];
    ep.cameras[name] = k;
    Array rgb = make_array(DType::kUInt8, {steps, h, w, 3});
    Array depth = make_array(DType::kFloat32, {steps, h, w});
    Array extrinsics = make_array(DType::kFloat64, {steps, 4, 4});
    Array pointmap, valid;
    if (options.pointmaps) {
      pointmap = make_array(DType::kFloat32, {steps, h, w, 3});
      valid = make_array(DType::kUInt8, {steps, h, w});
    }
    const auto frame = static_cast<size_t>(h * w);
    for (int64_t t = 0; t < steps; ++t) {
      const double s = steps > 1 ? double(t) / double(steps - 1) : 0.0;
      objects[scene.moving].center = moving_position(scene, s);
      const Pose pose = camera_pose(scene, options, cam, s);
      const uint64_t noise_key = splitmix64(
          options.seed ^ splitmix64((uint64_t(index) << 40) ^ (uint64_t(cam) << 32) ^ uint64_t(t)));
      const auto ut = static_cast<size_t>(t);
      render_frame(
          scene, objects, pose, k, noise_key, rgb.bytes.data() + ut * frame * 3,
          depth.as_mutable<float>().data() + ut * frame,
          options.pointmaps ? pointmap.as_mutable<float>().data() + ut * frame * 3 : nullptr,
          options.pointmaps ? valid.bytes.data() + ut * frame : nullptr);
      double* m = extrinsics.as_mutable<double>().data() + ut * 16;
      for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) m[r * 4 + c] = pose.r[r][c];
      }
      m[3] = pose.t.x;
      m[7] = pose.t.y;
      m[11] = pose.t.z;
      m[15] = 1.0;
    }
    ep.streams["rgb/" + name] = std::move(rgb);
    ep.streams["depth/" + name] = std::move(depth);
    if (options.pointmaps) {
      ep.streams["pointmap/" + name] = std::move(pointmap);
      ep.streams["pointmap_valid/" + name] = std::move(valid);
    }
    ep.streams["extrinsics/" + name] = std::move(extrinsics);
  }

  Array actions = make_array(DType::kFloat32, {steps, kActionDims});
  Array state = make_array(DType::kFloat32, {steps, kActionDims});
  Array timestamp = make_array(DType::kInt64, {steps});
  auto a = actions.as_mutable<float>();
  for (int64_t t = 0; t < steps; ++t) {
    const double s = steps > 1 ? double(t) / double(steps - 1) : 0.0;
    float* row = a.data() + t * kActionDims;
    for (int j = 0; j < kJoints; ++j)
      row[j] = static_cast<float>(scene.amplitude[j] *
                                  std::sin(2 * kPi * scene.cycles[j] * s + scene.phase[j]));
    // The gripper holds the object (closed, -1) through the middle of the episode.
    row[kJoints] = (4 * t >= steps && 4 * t < 3 * steps) ? -1.0f : 1.0f;
  }
  auto st = state.as_mutable<float>();
  for (int64_t t = 0; t < steps; ++t) {  // the state trails the commanded action by one step
    const int64_t from = t == 0 ? 0 : t - 1;
    std::memcpy(st.data() + t * kActionDims, a.data() + from * kActionDims,
                kActionDims * sizeof(float));
  }
  auto ts = timestamp.as_mutable<int64_t>();
  for (int64_t t = 0; t < steps; ++t)
    ts[static_cast<size_t>(t)] = kStartNs + index * kEpisodeNs + t * kStepNs;
  ep.streams["actions"] = std::move(actions);
  ep.streams["state"] = std::move(state);
  ep.streams["timestamp"] = std::move(timestamp);
  return ep;
}

Status write_synthetic_dataset(const std::filesystem::path& path, const SyntheticOptions& options,
                               WriterOptions writer_options,
                               const std::function<void(int, int)>& progress) {
  PMP_RETURN_IF_ERROR(check_options(options));
  auto opened = DatasetWriter::open(path, writer_options);
  if (!opened.ok()) return opened.status();
  DatasetWriter& writer = **opened;
  const auto specs = synthetic_stream_specs(options);
  std::vector<std::string> names;
  Status first;
  auto fail = [&first](const Status& s, const std::string& context) {
    if (first.ok() && !s.ok()) first = make_error(s.code, context + s.message);
  };
  for (const auto& spec : specs) {
    names.push_back(spec.name);
    fail(writer.declare_stream(spec), "synthetic dataset: ");
  }
  if (first.ok() && writer.manifest().episodes.empty() && writer.manifest().attrs.empty())
    writer.set_attrs({{"source", "synthetic"}});
  for (int i = 0; i < options.episodes && first.ok(); ++i) {
    const std::string key = key_of(options, i);
    if (!writer.has_episode(key)) {
      const std::string context = "synthetic episode " + std::to_string(i) + ": ";
      const SyntheticEpisode ep = make_synthetic_episode(options, i);
      auto begun = writer.begin_episode(key, names);
      if (!begun.ok()) {
        fail(begun.status(), context);
        break;
      }
      EpisodeWriter& episode = **begun;
      for (const auto& [cam, intrinsics] : ep.cameras) episode.set_camera(cam, intrinsics);
      episode.set_language(ep.language);
      episode.set_metadata(ep.metadata);
      const int64_t steps = ep.streams.at("timestamp").shape[0];
      // One step of every stream per iteration, as a recorder would, so the writer's chunk
      // buffering is exercised the way it is in practice.
      for (int64_t t = 0; t < steps && first.ok(); ++t) {
        for (const auto& spec : specs) {
          const auto step_bytes = static_cast<size_t>(spec.step_bytes());
          const Array& a = ep.streams.at(spec.name);
          fail(episode.append(spec.name, a.bytes.data() + static_cast<size_t>(t) * step_bytes,
                              step_bytes),
               context);
          if (!first.ok()) break;
        }
      }
      if (first.ok()) fail(episode.finish(), context);
    }
    if (progress && first.ok()) progress(i + 1, options.episodes);
  }
  // Close even after an error: finished episodes are committed, so a rerun resumes after them.
  fail(writer.close(), "synthetic dataset: ");
  return first;
}

}  // namespace pmp::formats
