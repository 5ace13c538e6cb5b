// The /api/ds/<id>/... requests of one dataset source (view/README.md lists them).
#pragma once

#include <atomic>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "reply.hpp"

namespace pmp::formats {
class Dataset;
struct EpisodeInfo;
}  // namespace pmp::formats

namespace pmp::view {

class DatasetPages {
 public:
  /// Opens the dataset's latest version (throws std::runtime_error with the open's message).
  explicit DatasetPages(const std::string& path);
  ~DatasetPages();
  /// The committed version these pages show.
  int64_t version() const;

  /// Streams, cameras, statistics, normalisers, versions, rate: what the facts panel shows.
  Reply info() const;
  /// A page of episodes, filtered: offset, limit (<= 500), task (exact), q (substring of the
  /// instruction or key, case-insensitive), min_len, max_len (steps), success (0/1).
  Reply episodes(const Query& q) const;
  /// One episode: metadata, cameras and their streams, language segments, low-dim streams.
  Reply episode(int64_t index) const;
  /// GET .../episode/<e>/image?camera=&kind=rgb|depth|pointmap|valid&step=[&format=jpeg]
  Reply image(int64_t index, const Query& q) const;
  /// GET .../episode/<e>/series?streams=a,b: every step of low-dim streams, with channel names.
  Reply series(int64_t index, const Query& q) const;
  /// GET .../episode/<e>/step?step=: camera poses and intrinsics, the instruction, the
  /// end-effector position, for the 3D view.
  Reply step(int64_t index, const Query& q) const;
  /// GET .../episode/<e>/cloud?step=[&max_points=][&cameras=a,b][&kind=pointcloud|patches]
  Reply cloud(int64_t index, const Query& q, int64_t max_points) const;
  /// GET .../verify: starts `pmp verify` of the whole version in the background on the first
  /// call; reports its progress and problems.
  Reply verify();

 private:
  const formats::EpisodeInfo& episode_at(int64_t index) const;
  int64_t step_of(const formats::EpisodeInfo& e, const Query& q) const;
  struct SearchRow;
  const std::vector<SearchRow>& search_rows() const;

  std::shared_ptr<formats::Dataset> dataset_;
  mutable std::once_flag search_once_;
  mutable std::vector<SearchRow> search_;
  mutable std::once_flag info_once_;
  mutable std::string info_;

  struct VerifyJob;
  std::mutex verify_mutex_;
  std::shared_ptr<VerifyJob> verify_;
  std::thread verify_thread_;
};

}  // namespace pmp::view
