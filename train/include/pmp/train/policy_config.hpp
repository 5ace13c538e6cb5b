// Configuration of a policy (encoders, fusion variant, backbone, language, EDM), its JSON form
// and the presets. Torch-free so that tools code can include it cheaply; the model built from
// it lives in policy.hpp.
//
// JSON form (every key optional; defaults are those of the structs below):
//
//   {"variant": "pmp", "cameras": [{"name": "static", "height": 128, "width": 128}],
//    "encoder": {"kind": "resnet18", "base_width": 16, "film": true, "norm": "group"},
//    "backbone": {"kind": "xblock", "blocks": 4, "heads": 4, "width": 128},
//    "language": {"source": "stored", "dim": 384}, "edm": {"sampling_steps": 4},
//    "action_dim": 7, "horizon": 10, "state_dim": 0, "object_state_dim": 0}
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

namespace pmp::train {

/// Which observations are encoded and how they are fused (MODEL.md §2).
enum class Variant {
  kRgb,            ///< one token per view from the RGB image
  kDepth,          ///< one token per view from the depth map (1 channel, metres)
  kPmpXyz,         ///< one token per view from the point map XYZ
  kPmp6ch,         ///< one token per view from XYZ+RGB stacked as 6 channels (early fusion)
  kPmpAdd,         ///< token(RGB) + token(XYZ) per view
  kPmpCat,         ///< token(RGB), token(XYZ) per view: PMP, the default
  kPmpAttn,        ///< a transformer fuses a view's RGB and XYZ tokens into one
  kPointNetXyz,    ///< DP3 PointNet on the fused FPS cloud, XYZ only (one token)
  kPointNetColor,  ///< DP3 PointNet on the fused FPS cloud, XYZ+RGB (one token)
  kPointPatch,     ///< shared MLP + max-pool per patch, transformer over patch tokens
  kState,          ///< no images: state and object_state tokens only (the privileged lane)
};

/// Whether the variant encodes per-camera images (RGB, depth or point maps).
bool uses_images(Variant v);
/// Whether the variant reads per-camera RGB (rgb/<cam>; PMP-6ch inside its 6 channels).
bool reads_rgb(Variant v);
/// Whether the variant reads per-camera point maps (pointmap/<cam>).
bool reads_pointmaps(Variant v);
/// Whether the variant reads a point cloud or point patches instead of images.
bool is_point_variant(Variant v);

/// 2-D image encoders. ConvNeXt-V2 sizes: atto 40 / femto 48 / pico 64 / nano 80 / tiny 96
/// channels in the first stage, doubling per stage.
enum class ImageEncoder {
  kResNet18,
  kResNet34,
  kResNet50,
  kConvNeXtV2Atto,
  kConvNeXtV2Femto,
  kConvNeXtV2Pico,
  kConvNeXtV2Nano,
  kConvNeXtV2Tiny,
};

/// Normalisation layers of the ResNets: BatchNorm (torchvision layout, so exported torchvision
/// weights load) or GroupNorm (channels/16 groups; batch-size independent).
enum class Norm { kBatch, kGroup };

/// The score network's block type: X-Blocks (mLSTM + SwiGLU) or the pre-norm causal Transformer
/// ablation.
enum class BackboneKind { kXBlock, kTransformer };

/// Where the language embedding comes from.
enum class LanguageSource {
  kNone,         ///< no language token, no FiLM
  kStored,       ///< Observation::lang_emb {B, dim}, e.g. CALVIN's stored MiniLM/CLIP vectors
  kVocabulary,   ///< a learned embedding {vocabulary size, dim} of the instruction vocabulary
  kTorchScript,  ///< a frozen TorchScript text encoder (instructions -> {B, dim})
};

/// One camera view: its stream name (rgb/<name>, pointmap/<name>, depth/<name>) and image size
/// in pixels (used for example inputs and benchmarks; the encoders pool globally).
struct CameraConfig {
  std::string name;
  int height = 64;
  int width = 64;
};

/// The per-view 2-D encoders.
struct ImageEncoderConfig {
  ImageEncoder kind = ImageEncoder::kResNet18;
  /// First-stage channels; 0 = the architecture's own (64 for ResNets, the size's for
  /// ConvNeXt-V2). Small values (8, 16) make CPU-sized encoders.
  int base_width = 0;
  /// FiLM from the language feature after each stage (zero-initialised); ignored without
  /// language.
  bool film = true;
  Norm norm = Norm::kBatch;  ///< ResNets only
  /// GroupNorm's channels per group (ResNets with norm: group). 16 gives the tiny presets'
  /// width-16 stem one group, i.e. a LayerNorm over the stem's channels; 4 gives it four.
  int group_channels = 16;
  /// 0: global average pooling of the last feature map (the paper's encoders). K > 0: a
  /// spatial softmax instead (robomimic, Diffusion Policy): a 1x1 conv to K maps, a softmax
  /// over positions, the expected (x, y) in [-1, 1] of each, 2K features. It keeps where things
  /// are, which pooling loses on small images.
  int keypoints = 0;
  /// ResNets only: the stem's 3x3 stride-2 max-pool. false keeps twice the resolution in every
  /// stage (4x the convolution cost), for small images.
  bool stem_pool = true;
  /// ResNets with keypoints: the stage (1..4) whose feature map the spatial softmax reads; 0 =
  /// the last. An earlier stage keeps more resolution (48x48 input: stage 1 is 12x12, stage 4
  /// 2x2).
  int keypoint_stage = 0;
  /// ResNets with keypoints, point-map encoders only: each keypoint also gives the expected
  /// input value under its softmax, i.e. the (workspace-normalised) world XYZ of what it
  /// attends to: 5K features instead of 2K. It reads positions off the point map in the frame
  /// the actions are in.
  bool keypoint_xyz = false;
};

/// The point-cloud baselines' encoders.
struct PointEncoderConfig {
  int patch_layers = 4;  ///< PointPatch: transformer blocks over the patch tokens
  int patch_heads = 4;   ///< PointPatch: attention heads
};

/// The score network.
struct BackboneConfig {
  BackboneKind kind = BackboneKind::kXBlock;
  int blocks = 4;   ///< X-Blocks (or Transformer blocks)
  int heads = 4;    ///< mLSTM / attention heads; must divide width / 2
  int width = 128;  ///< token width d
  /// X-Blocks: forget-gate biases linspace(3, 6) over the heads (the original xLSTM's init)
  /// instead of 0, so the action tokens see the conditioning tokens at initialisation.
  bool forget_bias_init = false;
};

/// The language conditioning.
struct LanguageConfig {
  LanguageSource source = LanguageSource::kNone;
  /// Size of the language feature: the stored embedding's, the TorchScript encoder's output,
  /// or the learned vocabulary embedding's.
  int dim = 512;
  std::vector<std::string> vocabulary;  ///< kVocabulary: the instructions, index = id
  std::string torchscript_path;         ///< kTorchScript: file saved with torch.jit.save
};

/// EDM diffusion settings (MODEL.md §4).
struct EdmConfig {
  double sigma_data = 0.5;
  double sigma_min = 0.001;
  double sigma_max = 80.0;
  double sigma_loc = std::log(0.5);  ///< training σ: log-logistic location (of ln σ)
  double sigma_scale = 0.5;          ///< training σ: log-logistic scale
  int sampling_steps = 4;            ///< DDIM steps at inference
};

/// An auxiliary head that regresses the privileged object state (the dataset's "object_state"
/// stream, mean-std normalised, e.g. pmp::sim::kObjectStateDim values) from the policy's
/// perception tokens: language and cameras, never the state tokens (the arm's pose late in an
/// episode gives the target away). A measuring instrument and a training signal: its held-out
/// error says how precisely the encoders locate what the task needs.
struct ObjectStateProbe {
  /// Weight of its mean squared error (normalised units) in the training loss; 0 = no head.
  double weight = 0;
  /// true: the head reads detached tokens, so it measures the features without shaping them
  /// (the policy trains exactly as without it); false: an auxiliary loss that teaches them.
  bool detach = false;
  /// true: the probe's (detached) estimate is fed to the backbone as the object-state token,
  /// a learnt state estimator trained on the privileged labels; inference needs no object
  /// state. Needs object_state_dim 0 (the true state is not an input).
  bool feed = false;
  int dim = 0;  ///< object-state size; 0 = taken from the dataset's stream
  /// Object-state index triples (x, y, z) read off the object points instead of the MLP:
  /// triple j is object point j's world position (policy.object_points; the first maps)
  /// through the fixed affine from the point maps' units to the normalised object state, so
  /// that only the attention can fit it; -1 leaves an axis to the MLP. E.g. {{0, 1, -1}}:
  /// the sim's target x, y (its z is the object's centre, below the surface points seen).
  std::vector<std::array<int, 3>> points;
  /// Per coordinate that `points` reads (triple by triple, x y z, skipping -1): normalised
  /// object state = point_scale x (the point's coordinate as the point maps enter the policy)
  /// + point_offset. pmp train sets both from the loader's normalisers (the workspace box and
  /// the object_state mean and std); empty = 1 and 0.
  std::vector<double> point_scale, point_offset;
};

/// probe.points flattened: per coordinate read off the object points, (object point j, axis
/// 0..2, object-state index), in the order of point_scale and point_offset.
struct ProbePointCoordinate {
  int point = 0, axis = 0, index = 0;
};
std::vector<ProbePointCoordinate> probe_point_coordinates(const ObjectStateProbe& probe);

/// Object points per camera (ObjectPoints in encoders.hpp): one more token per view, the
/// world positions of K attention maps over the view's pixels, read off its point map. For the
/// variants that read point maps; the maps see RGB too where the variant reads it (colour
/// names the object, the point map places it).
struct ObjectPointsConfig {
  int keypoints = 0;  ///< K maps; 0 = no object points
  int width = 32;     ///< channels of the full-resolution convolutions
  int layers = 4;     ///< 3x3 convolutions at stride 1 (receptive field 2·layers + 3 px with
                      ///< the last two dilated)
};

/// Everything needed to build a policy.
struct PolicyConfig {
  std::string name;  ///< preset name or user label
  Variant variant = Variant::kPmpCat;
  std::vector<CameraConfig> cameras = {{"static", 64, 64}};
  ImageEncoderConfig encoder;
  PointEncoderConfig points;
  int fusion_layers = 4;  ///< PMP-Attn: transformer blocks fusing a view's tokens
  ObjectPointsConfig object_points;
  BackboneConfig backbone;
  LanguageConfig language;
  EdmConfig edm;
  int action_dim = 7;  ///< A
  int horizon = 10;    ///< H, the action chunk
  int state_dim = 0;   ///< proprioception size; 0 = no state token
  /// Size of the "object_state" stream read as one more token (privileged object poses and
  /// fixture states, e.g. pmp::sim::kObjectStateDim); 0 = none.
  int object_state_dim = 0;
  ObjectStateProbe probe;
};

/// Parses a policy configuration; unknown keys and bad values throw std::invalid_argument
/// naming the key (e.g. "policy config: backbone.heads: expected an integer >= 1").
PolicyConfig policy_config_from_json(const nlohmann::json& json);
/// The JSON form that policy_config_from_json reads back to the same configuration.
nlohmann::json policy_config_to_json(const PolicyConfig& config);
/// Throws std::invalid_argument when the configuration cannot be built (heads not dividing
/// d/2, no cameras for an image variant, ...).
void validate(const PolicyConfig& config);

/// Names used in JSON and on the command line ("pmp", "resnet50", "convnextv2-tiny", ...).
std::string to_string(Variant v);
std::string to_string(ImageEncoder e);
std::string to_string(BackboneKind b);
std::string to_string(LanguageSource s);
Variant variant_from_string(const std::string& s);  ///< throws std::invalid_argument

/// A preset with what it reproduces.
struct PresetInfo {
  std::string name;
  std::string description;   ///< the configuration in words
  std::string paper_params;  ///< the paper's count for the setting ("147M"), or "" if none
};

/// Every preset, paper settings first, then the small CPU presets.
std::vector<PresetInfo> preset_list();
/// The named preset; throws std::invalid_argument listing the names if unknown.
PolicyConfig preset(const std::string& name);

/// Trainable parameters of the policy the configuration builds (constructs it on the CPU;
/// implemented with the model in policy.cpp).
struct ParameterCounts {
  int64_t encoders = 0;  ///< image / point encoders with their FiLM, projections and fusion
  int64_t language = 0;  ///< language token projection and vocabulary embedding
  int64_t backbone = 0;  ///< score network: σ embedding, token projections, blocks, output
  int64_t total = 0;
};
ParameterCounts count_parameters(const PolicyConfig& config);

}  // namespace pmp::train
