// Data-parallel communication for the trainer over PyTorch's c10d process groups: Gloo on the
// CPU, NCCL for CUDA tensors where LibTorch was built with it. Rendezvous through a TCP store
// at MASTER_ADDR:MASTER_PORT (rank 0 hosts it), as torchrun and SLURM launchers set up.
// Torch-free header: c10d stays inside distributed.cpp.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace at {
class Tensor;
}

namespace pmp::train {

/// The launcher's environment: RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT.
struct DistEnv {
  int rank = 0, world_size = 1, local_rank = 0;
  std::string master_addr = "127.0.0.1";
  int master_port = 29500;

  /// Reads the variables (absent: a single process). Throws std::invalid_argument naming a
  /// malformed or inconsistent variable.
  static DistEnv from_environment();
};

/// Collectives among the ranks of one job. With world_size 1 every operation is a no-op.
/// Operations block; one that waits past the timeout, or whose peer died, throws
/// std::runtime_error naming this rank and the operation.
class Communicator {
 public:
  /// Joins the job (blocks until every rank has joined, at most `timeout`). `cuda` selects
  /// NCCL (throws if LibTorch lacks it); otherwise Gloo over the interface that reaches
  /// MASTER_ADDR.
  static std::unique_ptr<Communicator> create(const DistEnv& env, bool cuda,
                                              std::chrono::milliseconds timeout);
  virtual ~Communicator() = default;

  virtual int rank() const = 0;
  virtual int world_size() const = 0;
  /// Name of the backend ("single", "gloo", "nccl").
  virtual std::string backend() const = 0;

  /// Sums each tensor over the ranks, in place (same shapes and dtypes on every rank).
  virtual void allreduce_sum(std::vector<at::Tensor>& tensors) = 0;
  /// Averages gradients over the ranks, in place: the tensors are flattened into buckets of
  /// about `bucket_bytes` per dtype and device, one all-reduce per bucket.
  void average_gradients(const std::vector<at::Tensor>& grads, size_t bucket_bytes = 25u << 20);
  /// Copies rank `root`'s values into every rank's tensors, in place.
  virtual void broadcast(std::vector<at::Tensor>& tensors, int root = 0) = 0;
  virtual void barrier() = 0;
};

/// A free TCP port on the loopback interface (for `pmp train --nproc`).
int free_local_port();

}  // namespace pmp::train
