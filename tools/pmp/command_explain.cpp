// `pmp explain`: where a trained policy looks. Grad-CAM++ maps over each camera's RGB and
// point-map input for one dataset frame, as PNG overlays and JSON (train/explain.hpp).
#include <torch/torch.h>

#include <cstdio>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cli.hpp"
#include "pmp/core/file.hpp"
#include "pmp/datasets/loader.hpp"
#include "pmp/evaluate/policy_eval.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/plot/plot.hpp"
#include "pmp/train/batch_adapter.hpp"
#include "pmp/train/checkpoint.hpp"
#include "pmp/train/explain.hpp"

namespace pmp::cli {

namespace fs = std::filesystem;

namespace {

/// Sample `i` of a batch of observations as a batch of one.
train::Observation observation_row(const train::Observation& o, int64_t i) {
  train::Observation r;
  const auto row = [&](const torch::Tensor& t) {
    return t.defined() ? t.slice(0, i, i + 1) : torch::Tensor();
  };
  for (const auto& [k, t] : o.rgb) r.rgb[k] = row(t);
  for (const auto& [k, t] : o.pointmap) r.pointmap[k] = row(t);
  for (const auto& [k, t] : o.depth) r.depth[k] = row(t);
  r.point_cloud = row(o.point_cloud);
  r.patches = row(o.patches);
  r.patch_centers = row(o.patch_centers);
  r.state = row(o.state);
  r.object_state = row(o.object_state);
  r.lang_emb = row(o.lang_emb);
  r.lang_id = row(o.lang_id);
  r.lang_tokens = row(o.lang_tokens);
  if (size_t(i) < o.instructions.size()) r.instructions = {o.instructions[size_t(i)]};
  return r;
}

/// The picture a person recognises for `input` at frame `t`: the camera's RGB when the
/// dataset has it, else its point map (false colour) or depth.
plot::Image base_picture(const formats::Dataset& ds, int64_t episode, int64_t t,
                         const std::string& input, int width, int height) {
  const std::string cam = input.substr(input.find('/') + 1);
  auto read = [&](const std::string& stream) {
    return ds.stream(stream)
               ? ds.read_array(episode, stream, t, t + 1)
               : pmp::Result<formats::Array>(pmp::make_error(pmp::StatusCode::kNotFound, stream));
  };
  if (auto rgb = read("rgb/" + cam); rgb.ok() && rgb->shape.size() == 4) {
    plot::Image img(int(rgb->shape[2]), int(rgb->shape[1]));
    const auto px = rgb->as<uint8_t>();
    img.rgb.assign(px.begin(), px.end());
    return img;
  }
  if (auto pm = read("pointmap/" + cam); pm.ok() && pm->dtype == formats::DType::kFloat32)
    return plot::pointmap_image(pm->as<float>(), int(pm->shape[2]), int(pm->shape[1]));
  if (auto d = read("depth/" + cam); d.ok() && d->dtype == formats::DType::kFloat32)
    return plot::depth_image(d->as<float>(), int(d->shape[2]), int(d->shape[1]));
  return plot::Image(width, height, {128, 128, 128});
}

/// `base` with the saliency `map` {H, W} in [0, 1] blended over it (blue low, red high).
plot::Image overlay(const plot::Image& base, const torch::Tensor& map) {
  const int h = int(map.size(0)), w = int(map.size(1));
  const auto values = map.contiguous();
  const plot::Image heat = plot::depth_image(
      std::span<const float>(values.data_ptr<float>(), size_t(h * w)), w, h, 0.0f, 1.0f);
  plot::Image out = base;
  if (base.width != w || base.height != h) return heat;
  const float* v = values.data_ptr<float>();
  for (int i = 0; i < w * h; ++i) {
    const float a = 0.25f + 0.5f * v[i];  // more heat, more colour
    for (int c = 0; c < 3; ++c)
      out.rgb[size_t(3 * i + c)] = uint8_t((1 - a) * float(base.rgb[size_t(3 * i + c)]) +
                                           a * float(heat.rgb[size_t(3 * i + c)]) + 0.5f);
  }
  return out;
}

}  // namespace

void register_explain(CLI::App& app) {
  auto* sub = app.add_subcommand(
      "explain", "Grad-CAM++ maps of where a trained policy looks, per camera input");
  struct Args {
    std::string checkpoint, data, episode = "0", out = "pmp-explain";
    int64_t frame = 0;
    int stage = -1;
    uint64_t seed = 0;
    bool json = false;
  };
  auto a = std::make_shared<Args>();
  sub->add_option("--checkpoint", a->checkpoint, "Training run directory (or checkpoint file)")
      ->required();
  sub->add_option("--data", a->data, "Dataset holding the observation")->required();
  sub->add_option("--episode", a->episode, "Episode index or key")->capture_default_str();
  sub->add_option("--frame", a->frame, "Step of the episode")->capture_default_str();
  sub->add_option("--out", a->out, "Output directory")->capture_default_str();
  sub->add_option("--stage", a->stage,
                  "Encoder stage whose feature map is explained (default: the deepest at least "
                  "4x4)");
  sub->add_option("--seed", a->seed, "Noise of the sampled chunk and of the score")
      ->capture_default_str();
  sub->add_flag("--json", a->json, "Print the summary as JSON");
  sub->footer(
      "The score is how well the denoiser reproduces the policy's own predicted chunk at "
      "sigma_data; Grad-CAM++ weighs each stage's feature maps by the positive gradients of "
      "that score. Writes OUT/explain.png (per input: the picture and its overlay) and "
      "OUT/explain.json.");
  set_body(sub, [a] {
    train::LoadedPolicy p = train::load_policy(a->checkpoint);
    auto ds = check(formats::Dataset::open(a->data));
    const formats::EpisodeInfo& e = resolve_episode(*ds, a->episode);
    if (a->frame < 0 || a->frame >= e.num_steps)
      throw UserError("explain: --frame " + std::to_string(a->frame) + " is outside episode " +
                      std::to_string(e.index) + " ('" + e.key + "', " +
                      std::to_string(e.num_steps) + " steps)");
    datasets::LoaderConfig lc = evaluate::offline_reader(p.loader);
    lc.episode_indices = {e.index};
    lc.episode_keys.clear();
    lc.metadata_filter = nlohmann::json::object();
    lc.split = datasets::SplitPart::kAll;
    lc.val_fraction = 0;
    lc.batch_size = int(e.num_steps);
    lc.drop_last = false;
    auto loader = check(datasets::Loader::open(a->data, lc));
    std::optional<train::Observation> obs;
    while (auto b = loader->next()) {
      for (size_t i = 0; i < b->samples.size(); ++i)
        if (b->samples[i].step == a->frame) {
          const train::Batch batch = train::to_train_batch(*b, torch::kCPU, lc.action);
          obs = observation_row(batch.observation, int64_t(i));
        }
      if (obs) break;
    }
    if (!obs)
      throw UserError("explain: step " + std::to_string(a->frame) + " of episode '" + e.key +
                      "' is not a sample of the policy's reader");
    const auto maps = train::explain_policy(p.policy, *obs, a->seed, a->stage);
    const fs::path out = a->out;
    fs::create_directories(out);
    plot::ImageGrid grid;
    grid.title = "Grad-CAM++ of " + train::to_string(p.policy->config().variant) + ", episode '" +
                 e.key + "' step " + std::to_string(a->frame);
    grid.column_labels = {"input", "Grad-CAM++ or attention"};
    nlohmann::json inputs = nlohmann::json::array();
    for (const auto& m : maps) {
      const plot::Image base =
          base_picture(*ds, e.index, a->frame, m.input, int(m.map.size(1)), int(m.map.size(0)));
      grid.rows.push_back({base, overlay(base, m.map)});
      grid.row_labels.push_back(m.input);
      // Where the mass of the map lies, pixels (x right, y down).
      const auto total = m.map.sum().item<double>();
      const auto ys = torch::arange(m.map.size(0), torch::kFloat32).view({-1, 1});
      const auto xs = torch::arange(m.map.size(1), torch::kFloat32).view({1, -1});
      inputs.push_back(
          {{"input", m.input},
           {"stage", m.stage},
           {"peak", m.peak},
           {"centroid_px", total > 0 ? nlohmann::json{(m.map * xs).sum().item<double>() / total,
                                                      (m.map * ys).sum().item<double>() / total}
                                     : nlohmann::json(nullptr)}});
    }
    plot::write_image_grid(grid, out / "explain.png");
    const nlohmann::json summary = {{"checkpoint", p.file.string()},
                                    {"episode", e.key},
                                    {"frame", a->frame},
                                    {"inputs", inputs},
                                    {"png", (out / "explain.png").string()}};
    pmp::write_file_atomic_or_throw(out / "explain.json", summary.dump(2) + "\n");
    if (a->json) {
      std::printf("%s\n", summary.dump(2).c_str());
    } else {
      for (const auto& i : inputs)
        std::printf("%-18s stage %d  peak %.3g\n", i["input"].get<std::string>().c_str(),
                    i["stage"].get<int>(), i["peak"].get<double>());
      std::printf("wrote %s\n", (out / "explain.png").c_str());
    }
    return kExitOk;
  });
}

}  // namespace pmp::cli
