// Shared fixtures of the policy-server tests: a small synthetic RGB-D dataset with stored
// normalisers, a micro PMP policy "loaded" in memory the way load_policy returns one, and raw
// observations taken from the dataset's episodes (what a robot would send).
#pragma once

#include <ATen/Parallel.h>
#include <gtest/gtest.h>

#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "pmp/datasets/loader.hpp"
#include "pmp/evaluate/inference.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/formats/synthetic.hpp"
#include "pmp/preprocess/normalizers.hpp"
#include "pmp/train/checkpoint.hpp"
#include "test_support.hpp"

namespace pmp::evaluate::testing {

inline constexpr int kHeight = 12, kWidth = 16;

/// The reader configuration the micro policy was "trained" with: both cameras' RGB and
/// on-the-fly point maps, state; min-max actions and state, mean-std point maps.
inline datasets::LoaderConfig micro_loader() {
  datasets::LoaderConfig c;
  c.observations = {"rgb/static", "pointmap/static", "rgb/gripper", "pointmap/gripper", "state"};
  c.action_chunk = 4;
  c.pointmaps = datasets::PointmapSource::kOnTheFly;
  c.min_depth = 0.05f;
  c.max_depth = 3.0f;
  c.normalize = {{"actions", datasets::NormMode::kMinMax},
                 {"state", datasets::NormMode::kMinMax},
                 {"pointmap/static", datasets::NormMode::kMeanStd},
                 {"pointmap/gripper", datasets::NormMode::kMeanStd}};
  c.batch_size = 1;
  c.workers = 1;
  c.shuffle = datasets::ShuffleMode::kNone;
  c.epochs = 1;
  c.language = true;
  return c;
}

/// A PMP (Cat) policy small enough to answer in a few milliseconds on one core.
inline train::PolicyConfig micro_config() {
  train::PolicyConfig c;
  c.name = "micro-serve";
  c.variant = train::Variant::kPmpCat;
  c.cameras = {{"static", kHeight, kWidth}, {"gripper", kHeight, kWidth}};
  c.encoder = {train::ImageEncoder::kResNet18, 8, true, train::Norm::kGroup};
  c.backbone = {train::BackboneKind::kXBlock, 1, 2, 32};
  c.language = {
      train::LanguageSource::kVocabulary, 16, {"pick up the block", "push the button"}, ""};
  c.edm.sampling_steps = 2;
  c.action_dim = 8;
  c.horizon = 4;
  c.state_dim = 8;
  return c;
}

/// The synthetic dataset, its normalisers and the policy, built once per test program.
class ServeEnvironment {
 public:
  static ServeEnvironment& get() {
    static ServeEnvironment env;
    return env;
  }

  const std::filesystem::path& dataset_path() const { return path_; }
  const formats::Dataset& dataset() const { return *dataset_; }
  const datasets::Normalization& normalization() const { return normalization_; }

  /// A fresh LoadedPolicy sharing the one module (weights seeded, so identical every run).
  train::LoadedPolicy policy(datasets::LoaderConfig loader = micro_loader()) const {
    train::LoadedPolicy p;
    p.policy = policy_;
    p.loader = std::move(loader);
    p.normalization = normalization_;
    p.step = 7;
    p.file = "in-memory";
    p.dataset.path = path_.string();
    return p;
  }

  /// The raw observation of (episode, step) as a robot would send it: RGB, float32 depth,
  /// intrinsics and camera pose per camera, and the state. Views into `hold`.
  struct Frame {
    std::vector<formats::Array> hold;
    RawObservation obs;
  };
  Frame frame(int64_t episode, int64_t step) const {
    Frame f;
    f.hold.reserve(16);
    const auto& e = dataset_->episodes()[size_t(episode)];
    const auto read = [&](const std::string& stream) -> const formats::Array& {
      auto a = dataset_->read_array(episode, stream, step, step + 1);
      EXPECT_TRUE(a.ok()) << stream;
      f.hold.push_back(std::move(a).value());
      auto& arr = f.hold.back();
      arr.shape.erase(arr.shape.begin());  // drop the step axis
      return arr;
    };
    for (const std::string cam : {"static", "gripper"}) {
      auto& c = f.obs.cameras[cam];
      const auto& rgb = read("rgb/" + cam);
      c.rgb = {rgb.dtype, rgb.shape, rgb.bytes.data()};
      const auto& depth = read("depth/" + cam);
      c.depth = {depth.dtype, depth.shape, depth.bytes.data()};
      const auto& pose = read("extrinsics/" + cam);
      std::array<double, 16> m;
      std::memcpy(m.data(), pose.bytes.data(), sizeof m);
      c.camera_to_world = m;
      c.intrinsics = e.cameras.at(cam);
    }
    const auto& state = read("state");
    f.obs.state = {state.dtype, state.shape, state.bytes.data()};
    f.obs.instruction = "push the button";
    return f;
  }

 private:
  ServeEnvironment() {
    at::set_num_threads(1);
    path_ = dir_.path() / "ds";
    formats::SyntheticOptions o;
    o.episodes = 2;
    o.steps = 5;
    o.width = kWidth;
    o.height = kHeight;
    o.pointmaps = true;  // stored point maps give the statistics of pointmap/<cam>
    o.seed = 3;
    EXPECT_TRUE(formats::write_synthetic_dataset(path_, o).ok());
    {
      auto ds = formats::Dataset::open(path_);
      auto n = preprocess::compute_normalizers(
          **ds, {"actions", "state", "pointmap/static", "pointmap/gripper"});
      EXPECT_TRUE(n.ok()) << n.status().message;
      EXPECT_TRUE(preprocess::store_normalizers(path_, *n).ok());
    }
    dataset_ = std::move(formats::Dataset::open(path_)).value();
    normalization_ =
        std::move(datasets::Normalization::from_dataset(*dataset_, micro_loader().normalize))
            .value();
    torch::manual_seed(11);
    policy_ = train::Policy(micro_config());
    policy_->eval();
  }

  pmp::testing::TempDir dir_;
  std::filesystem::path path_;
  std::shared_ptr<formats::Dataset> dataset_;
  datasets::Normalization normalization_;
  train::Policy policy_{nullptr};
};

/// Bitwise equality of two chunks' actions.
inline bool same_actions(const ActionChunk& a, const ActionChunk& b) {
  return a.horizon == b.horizon && a.action_dim == b.action_dim &&
         a.actions.size() == b.actions.size() &&
         std::memcmp(a.actions.data(), b.actions.data(), a.actions.size() * sizeof(float)) == 0;
}

}  // namespace pmp::evaluate::testing
