// ALOHA / ACT HDF5 source (aloha.hpp).
#include "pmp/ingest/aloha.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <set>

#include "hdf5_io.hpp"
#include "hdf5_sources.hpp"

namespace pmp::ingest {

using formats::DType;
using formats::StreamSpec;

namespace fs = std::filesystem;

namespace {

constexpr size_t kAlohaBatchBytes = 48u << 20;  ///< decoded image bytes per batch of steps
const std::string kImages = "/observations/images";

/// The joint streams besides actions and state, as (pmp name, HDF5 path).
const std::vector<std::pair<std::string, std::string>> kExtraJoints = {
    {"qvel", "/observations/qvel"},
    {"effort", "/observations/effort"},
    {"base_action", "/base_action"}};

struct AlohaCamera {
  std::string name;
  int64_t height = 0, width = 0;
  std::optional<CameraParams> params;
  int compress_row = 0;  ///< row of /compress_len
};

/// Whether a file is the compressed variant (root attribute compress, a NumPy bool).
Result<bool> is_compressed(const h5::File& file) {
  auto c = file.number_attr("/", "compress");
  if (!c.ok()) return c.status();
  return c->has_value() && **c != 0;
}

class AlohaSource final : public Source {
 public:
  explicit AlohaSource(AlohaOptions options) : opt_(std::move(options)) {}

  std::string name() const override { return "aloha"; }

  Result<std::vector<SourceEpisode>> list_episodes() override {
    std::error_code ec;
    if (!fs::is_directory(opt_.dir, ec))
      return make_error(StatusCode::kNotFound, opt_.dir.string() + ": no such folder");
    std::vector<std::string> names;
    for (const auto& entry : fs::directory_iterator(opt_.dir, ec)) {
      const std::string n = entry.path().filename().string();
      if (entry.is_regular_file() && n.rfind("episode_", 0) == 0 &&
          entry.path().extension() == ".hdf5")
        names.push_back(n);
    }
    if (ec) return make_error(StatusCode::kIoError, opt_.dir.string() + ": " + ec.message());
    h5::sort_numerically(names, "episode_");
    std::vector<SourceEpisode> episodes;
    for (const auto& n : names)
      episodes.push_back({fs::path(n).stem().string(), (opt_.dir / n).string(), 0});
    if (episodes.empty())
      return make_error(StatusCode::kNotFound, opt_.dir.string() + ": no episode_*.hdf5 files");
    first_ = episodes.front().origin;
    return episodes;
  }

  Result<std::vector<StreamSpec>> streams() override {
    PMP_RETURN_IF_ERROR(learn_layout());
    std::vector<StreamSpec> specs;
    for (const auto& c : cams_) {
      specs.push_back(make_stream_spec("rgb/" + c.name, DType::kUInt8, {c.height, c.width, 3}));
      if (c.params && c.params->camera_to_world)
        specs.push_back(make_stream_spec("extrinsics/" + c.name, DType::kFloat32, {4, 4},
                                         {{"frame", "camera_to_world"}, {"unit", "m"}}));
    }
    specs.push_back(make_stream_spec("actions", DType::kFloat32, {action_dim_}));
    specs.push_back(make_stream_spec("state", DType::kFloat32, {state_dim_},
                                     {{"source", "observations/qpos"}}));
    for (const auto& [name, dim] : extra_)
      specs.push_back(make_stream_spec(name, DType::kFloat32, {dim}));
    specs.push_back(make_stream_spec("timestamp", DType::kInt64, {}, {{"unit", "ns"}}));
    return specs;
  }

  nlohmann::json attrs() const override {
    std::vector<std::string> cams;
    for (const auto& c : cams_) cams.push_back(c.name);
    return {{"folder", opt_.dir.filename().string()},
            {"rate_hz", opt_.rate_hz},
            {"compressed", compressed_},
            {"jpeg_channels", opt_.jpeg_channels},
            {"cameras", cams},
            {"camera_order", opt_.camera_order}};
  }

  Result<EpisodeReport> convert(const SourceEpisode& episode, formats::EpisodeWriter& out) override;

 private:
  Status learn_layout();
  /// Decodes frame `t` of camera `c` (its bytes at `jpeg`, `size` long) into `rgb`.
  Status decode(const h5::File& file, const AlohaCamera& c, int64_t t, const uint8_t* jpeg,
                size_t size, uint8_t* rgb) const;

  AlohaOptions opt_;
  std::string first_;
  std::vector<AlohaCamera> cams_;
  bool compressed_ = false;
  int64_t action_dim_ = 0, state_dim_ = 0;
  std::vector<std::pair<std::string, int64_t>> extra_;  ///< qvel, effort, base_action present
};

Status AlohaSource::decode(const h5::File& file, const AlohaCamera& c, int64_t t,
                           const uint8_t* jpeg, size_t size, uint8_t* rgb) const {
  const std::string where = file.where(kImages + "/" + c.name) + ": frame " + std::to_string(t);
  cv::Mat image;
  try {
    image = cv::imdecode(cv::Mat(1, static_cast<int>(size), CV_8U, const_cast<uint8_t*>(jpeg)),
                         cv::IMREAD_COLOR);
  } catch (const cv::Exception& e) {
    return make_error(StatusCode::kCorrupt, where + ": not a decodable JPEG (" + e.what() + ")");
  }
  if (image.empty()) return make_error(StatusCode::kCorrupt, where + ": not a decodable JPEG");
  if (image.rows != c.height || image.cols != c.width)
    return make_error(StatusCode::kCorrupt, where + ": decodes to " + std::to_string(image.cols) +
                                                "x" + std::to_string(image.rows) + ", expected " +
                                                std::to_string(c.width) + "x" +
                                                std::to_string(c.height));
  cv::Mat target(image.rows, image.cols, CV_8UC3, rgb);
  if (opt_.jpeg_channels == "bgr")
    cv::cvtColor(image, target, cv::COLOR_BGR2RGB);
  else
    image.copyTo(target);
  return OkStatus();
}

Status AlohaSource::learn_layout() {
  auto file = h5::File::open(first_);
  if (!file.ok()) return file.status();
  auto compressed = is_compressed(*file);
  if (!compressed.ok()) return compressed.status();
  compressed_ = *compressed;
  auto names = file->members(kImages);
  if (!names.ok()) return names.status();
  if (names->empty())
    return make_error(StatusCode::kCorrupt, file->where(kImages) + ": no cameras");
  std::vector<std::string> order = opt_.camera_order.empty() ? *names : opt_.camera_order;
  {
    std::vector<std::string> a = order, b = *names;
    std::sort(a.begin(), a.end());
    std::sort(b.begin(), b.end());
    if (a != b) {
      std::string list;
      for (const auto& n : *names) list += (list.empty() ? "" : ", ") + n;
      return make_error(StatusCode::kInvalidArgument, "camera order must name each camera of " +
                                                          file->where(kImages) + " once: " + list);
    }
  }
  std::set<std::string> known(names->begin(), names->end());
  PMP_RETURN_IF_ERROR(check_camera_names(opt_.cameras, known, first_));
  for (const auto& n : *names) {
    AlohaCamera c;
    c.name = n;
    c.compress_row = static_cast<int>(std::find(order.begin(), order.end(), n) - order.begin());
    if (auto it = opt_.cameras.find(n); it != opt_.cameras.end()) {
      c.params = it->second;
      if (c.params->hand_eye)
        return make_error(StatusCode::kInvalidArgument,
                          "camera '" + n +
                              "': hand_eye needs end-effector poses, which ALOHA "
                              "files do not hold; give camera_to_world or nothing");
    }
    auto d = file->dataset(kImages + "/" + n);
    if (!d.ok()) return d.status();
    if (compressed_) {
      PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kUnsignedInt}, {-1, -1}, "padded JPEG bytes"));
      if (d->rows() == 0) return make_error(StatusCode::kCorrupt, d->where() + ": no frames");
      // The image size comes from the first frame.
      std::vector<uint8_t> bytes(static_cast<size_t>(d->info().shape[1]));
      PMP_RETURN_IF_ERROR(d->read_rows(0, 1, H5T_NATIVE_UINT8, bytes.data(), bytes.size()));
      cv::Mat image = cv::imdecode(cv::Mat(1, static_cast<int>(bytes.size()), CV_8U, bytes.data()),
                                   cv::IMREAD_COLOR);
      if (image.empty())
        return make_error(StatusCode::kCorrupt, d->where() + ": frame 0: not a decodable JPEG");
      c.height = image.rows;
      c.width = image.cols;
    } else {
      PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kUnsignedInt}, {-1, -1, -1, 3}, "uint8 RGB images"));
      c.height = d->info().shape[1];
      c.width = d->info().shape[2];
    }
    if (d->info().element_bytes != 1)
      return make_error(StatusCode::kCorrupt,
                        d->where() + ": expected uint8, found " + d->info().dtype_name());
    cams_.push_back(std::move(c));
  }
  auto action = file->dataset("/action");
  if (!action.ok()) return action.status();
  PMP_RETURN_IF_ERROR(action->expect({h5::Kind::kFloat}, {-1, -1}, "actions"));
  action_dim_ = action->info().shape[1];
  auto qpos = file->dataset("/observations/qpos");
  if (!qpos.ok()) return qpos.status();
  PMP_RETURN_IF_ERROR(qpos->expect({h5::Kind::kFloat}, {-1, -1}, "joint positions"));
  state_dim_ = qpos->info().shape[1];
  for (const auto& [name, path] : kExtraJoints) {
    if (!file->exists(path)) continue;
    auto d = file->dataset(path);
    if (!d.ok()) return d.status();
    PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kFloat}, {-1, -1}, name));
    extra_.emplace_back(name, d->info().shape[1]);
  }
  return OkStatus();
}

Result<EpisodeReport> AlohaSource::convert(const SourceEpisode& episode,
                                           formats::EpisodeWriter& out) {
  auto file = h5::File::open(episode.origin);
  if (!file.ok()) return file.status();
  auto compressed = is_compressed(*file);
  if (!compressed.ok()) return compressed.status();
  if (*compressed != compressed_)
    return make_error(StatusCode::kCorrupt, file->where("/") + ": attribute compress is " +
                                                (*compressed ? "true" : "false") +
                                                " but the first episode's is " +
                                                (compressed_ ? "true" : "false"));
  auto action_d = file->dataset("/action");
  if (!action_d.ok()) return action_d.status();
  const int64_t steps = action_d->rows();
  if (steps <= 0) return make_error(StatusCode::kCorrupt, action_d->where() + ": no steps");
  auto actions = read_float_rows(*file, "/action", steps, {action_dim_}, "actions");
  if (!actions.ok()) return actions.status();
  auto state = read_float_rows(*file, "/observations/qpos", steps, {state_dim_},
                               "joint positions, one row per action");
  if (!state.ok()) return state.status();
  std::vector<std::vector<float>> extra;
  for (const auto& [name, dim] : extra_) {
    const auto it = std::find_if(kExtraJoints.begin(), kExtraJoints.end(),
                                 [&](const auto& p) { return p.first == name; });
    auto v = read_float_rows(*file, it->second, steps, {dim}, name + ", one row per action");
    if (!v.ok()) return v.status();
    extra.push_back(std::move(*v));
  }

  // Images: open and check every camera before writing anything.
  std::vector<h5::Dataset> images;
  std::vector<std::vector<int64_t>> lengths(cams_.size());
  int64_t step_bytes = 1;
  for (const auto& c : cams_) {
    auto d = file->dataset(kImages + "/" + c.name);
    if (!d.ok()) return d.status();
    if (compressed_) {
      PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kUnsignedInt}, {steps, -1},
                                    "padded JPEG bytes, one row per action"));
    } else {
      PMP_RETURN_IF_ERROR(d->expect({h5::Kind::kUnsignedInt}, {steps, c.height, c.width, 3},
                                    "uint8 RGB images, one per action"));
    }
    if (d->info().element_bytes != 1)
      return make_error(StatusCode::kCorrupt,
                        d->where() + ": expected uint8, found " + d->info().dtype_name());
    step_bytes += c.height * c.width * 3 + (compressed_ ? d->info().shape[1] : 0);
    images.push_back(std::move(*d));
  }
  std::vector<std::string> warnings;
  if (compressed_) {
    if (file->exists("/compress_len")) {
      auto d = file->dataset("/compress_len");
      if (!d.ok()) return d.status();
      PMP_RETURN_IF_ERROR(d->expect(
          {h5::Kind::kFloat, h5::Kind::kSignedInt, h5::Kind::kUnsignedInt},
          {static_cast<int64_t>(cams_.size()), steps}, "JPEG lengths per camera and step"));
      auto v = d->read_all<double>();
      if (!v.ok()) return v.status();
      for (size_t i = 0; i < cams_.size(); ++i) {
        const size_t row = static_cast<size_t>(cams_[i].compress_row);
        for (int64_t t = 0; t < steps; ++t) {
          const double n = (*v)[row * static_cast<size_t>(steps) + static_cast<size_t>(t)];
          const int64_t padded_i = images[i].info().shape[1];
          if (!(n >= 1 && n <= double(padded_i) && n == std::floor(n)))
            return make_error(StatusCode::kCorrupt,
                              d->where() + ": camera '" + cams_[i].name + "' frame " +
                                  std::to_string(t) + ": length " + std::to_string(n) +
                                  " is not a whole number in [1, " + std::to_string(padded_i) +
                                  "] (the padded length)");
          lengths[i].push_back(static_cast<int64_t>(n));
        }
      }
    } else {
      warnings.push_back("no /compress_len: JPEGs decoded from their padded rows");
      for (size_t i = 0; i < cams_.size(); ++i)
        lengths[i].assign(static_cast<size_t>(steps), images[i].info().shape[1]);
    }
  }

  for (const auto& c : cams_) {
    if (!c.params) continue;
    auto k =
        intrinsics_for(*c.params, c.name, static_cast<int>(c.width), static_cast<int>(c.height));
    if (!k.ok()) return make_error(k.status().code, episode.origin + ": " + k.status().message);
    if (*k) out.set_camera(c.name, **k);
  }
  nlohmann::json meta = {
      {"source", "aloha"}, {"file", episode.origin}, {"compressed", compressed_}};
  auto sim = file->number_attr("/", "sim");
  if (sim.ok() && *sim) meta["sim"] = **sim != 0;
  out.set_metadata(std::move(meta));

  const int64_t batch =
      std::clamp<int64_t>(static_cast<int64_t>(kAlohaBatchBytes) / step_bytes, 1, steps);
  const auto timestamps = fixed_rate_timestamps(steps, opt_.rate_hz);
  std::vector<uint8_t> rgb, jpeg;
  for (int64_t t0 = 0; t0 < steps; t0 += batch) {
    const int64_t t1 = std::min(steps, t0 + batch), n = t1 - t0;
    for (size_t i = 0; i < cams_.size(); ++i) {
      const AlohaCamera& c = cams_[i];
      const auto frame = static_cast<size_t>(c.height * c.width * 3);
      rgb.resize(static_cast<size_t>(n) * frame);
      if (compressed_) {
        const auto row = static_cast<size_t>(images[i].info().shape[1]);
        jpeg.resize(static_cast<size_t>(n) * row);
        PMP_RETURN_IF_ERROR(
            images[i].read_rows(t0, t1, H5T_NATIVE_UINT8, jpeg.data(), jpeg.size()));
        for (int64_t t = t0; t < t1; ++t) {
          const uint8_t* bytes = jpeg.data() + static_cast<size_t>(t - t0) * row;
          const auto size = static_cast<size_t>(lengths[i][static_cast<size_t>(t)]);
          // A JPEG ends with the EOI marker; a length that does not land on one means the
          // compress_len rows are in another camera order (or the file is damaged).
          if (file->exists("/compress_len") &&
              (size < 2 || bytes[size - 2] != 0xFF || bytes[size - 1] != 0xD9))
            return make_error(StatusCode::kCorrupt,
                              file->where("/compress_len") + ": camera '" + c.name + "' frame " +
                                  std::to_string(t) + ": length " + std::to_string(size) +
                                  " does not end at a JPEG end marker (camera order wrong? see "
                                  "--camera-order)");
          PMP_RETURN_IF_ERROR(
              decode(*file, c, t, bytes, size, rgb.data() + static_cast<size_t>(t - t0) * frame));
        }
      } else {
        PMP_RETURN_IF_ERROR(images[i].read_rows(t0, t1, H5T_NATIVE_UINT8, rgb.data(), rgb.size()));
      }
      PMP_RETURN_IF_ERROR(out.append("rgb/" + c.name, rgb.data(), rgb.size()));
      if (c.params && c.params->camera_to_world) {
        const auto pose = pose_floats(*c.params->camera_to_world);
        for (int64_t t = 0; t < n; ++t)
          PMP_RETURN_IF_ERROR(
              out.append("extrinsics/" + c.name, pose.data(), pose.size() * sizeof(float)));
      }
    }
    PMP_RETURN_IF_ERROR(out.append("actions", actions->data() + t0 * action_dim_,
                                   static_cast<size_t>(n * action_dim_) * sizeof(float)));
    PMP_RETURN_IF_ERROR(out.append("state", state->data() + t0 * state_dim_,
                                   static_cast<size_t>(n * state_dim_) * sizeof(float)));
    for (size_t j = 0; j < extra_.size(); ++j) {
      const int64_t dim = extra_[j].second;
      PMP_RETURN_IF_ERROR(out.append(extra_[j].first, extra[j].data() + t0 * dim,
                                     static_cast<size_t>(n * dim) * sizeof(float)));
    }
    PMP_RETURN_IF_ERROR(
        out.append("timestamp", timestamps.data() + t0, static_cast<size_t>(n) * sizeof(int64_t)));
  }
  EpisodeReport report;
  report.frames = steps;
  report.warnings = std::move(warnings);
  return report;
}

}  // namespace

Result<std::unique_ptr<Source>> make_aloha_source(const AlohaOptions& options) {
  if (!(options.rate_hz > 0 && std::isfinite(options.rate_hz)))
    return make_error(StatusCode::kInvalidArgument,
                      "aloha: the rate must be a positive number of Hz");
  if (options.jpeg_channels != "rgb" && options.jpeg_channels != "bgr")
    return make_error(
        StatusCode::kInvalidArgument,
        "aloha: JPEG channel order must be rgb or bgr, not '" + options.jpeg_channels + "'");
  return std::unique_ptr<Source>(new AlohaSource(options));
}

}  // namespace pmp::ingest
