// Data-parallel collectives (distributed.hpp) over c10d: TCP store rendezvous, Gloo process
// group on the CPU, NCCL when built against a CUDA LibTorch (PMP_WITH_NCCL).
#include "pmp/train/distributed.hpp"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <torch/torch.h>
#include <unistd.h>

#include <cstdlib>
#include <map>
#include <stdexcept>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#if PMP_WITH_NCCL
#include <torch/csrc/distributed/c10d/ProcessGroupNCCL.hpp>
#endif

namespace pmp::train {
namespace {

int env_int(const char* name, int fallback, int min) {
  const char* v = std::getenv(name);
  if (!v || !*v) return fallback;
  char* end = nullptr;
  const long x = std::strtol(v, &end, 10);
  if (*end != '\0' || x < min || x > 1 << 30)
    throw std::invalid_argument(std::string("environment variable ") + name + "=" + v +
                                ": expected an integer >= " + std::to_string(min));
  return int(x);
}

// Applies `op` to one flat tensor per (dtype, device) group of `tensors` of at most about
// `bucket_bytes`, then copies the results back.
template <class Op>
void bucketed(const std::vector<at::Tensor>& tensors, size_t bucket_bytes, Op op) {
  torch::NoGradGuard no_grad;  // the tensors may be parameters (broadcast of the weights)
  std::map<std::pair<int, std::string>, std::vector<at::Tensor>> groups;
  for (const auto& t : tensors)
    if (t.defined() && t.numel() > 0) groups[{int(t.scalar_type()), t.device().str()}].push_back(t);
  for (auto& [key, list] : groups) {
    size_t i = 0;
    while (i < list.size()) {
      std::vector<at::Tensor> bucket;
      size_t bytes = 0;
      while (i < list.size() && (bucket.empty() || bytes + list[i].nbytes() <= bucket_bytes)) {
        bytes += list[i].nbytes();
        bucket.push_back(list[i++]);
      }
      std::vector<at::Tensor> flat_views;
      for (const auto& t : bucket) flat_views.push_back(t.reshape({-1}));
      at::Tensor flat = bucket.size() == 1 ? flat_views[0].contiguous() : torch::cat(flat_views);
      op(flat);
      int64_t at = 0;
      for (auto& t : bucket) {
        const int64_t n = t.numel();
        if (flat.data_ptr() != t.data_ptr()) t.copy_(flat.slice(0, at, at + n).view(t.sizes()));
        at += n;
      }
    }
  }
}

class Single final : public Communicator {
 public:
  int rank() const override { return 0; }
  int world_size() const override { return 1; }
  std::string backend() const override { return "single"; }
  void allreduce_sum(std::vector<at::Tensor>&) override {}
  void broadcast(std::vector<at::Tensor>&, int) override {}
  void barrier() override {}
};

class ProcessGroupCommunicator final : public Communicator {
 public:
  ProcessGroupCommunicator(c10::intrusive_ptr<c10d::Store> store,
                           c10::intrusive_ptr<c10d::ProcessGroup> group, std::string backend,
                           int rank, int world)
      : store_(std::move(store)),
        group_(std::move(group)),
        backend_(std::move(backend)),
        rank_(rank),
        world_(world) {}

  int rank() const override { return rank_; }
  int world_size() const override { return world_; }
  std::string backend() const override { return backend_; }

  void allreduce_sum(std::vector<at::Tensor>& tensors) override {
    bucketed(tensors, size_t(1) << 62, [&](at::Tensor& flat) {
      std::vector<at::Tensor> one{flat};
      run("all-reduce", [&] { return group_->allreduce(one); });
    });
  }
  void broadcast(std::vector<at::Tensor>& tensors, int root) override {
    bucketed(tensors, size_t(1) << 62, [&](at::Tensor& flat) {
      std::vector<at::Tensor> one{flat};
      c10d::BroadcastOptions o;
      o.rootRank = root;
      run("broadcast", [&] { return group_->broadcast(one, o); });
    });
  }
  void barrier() override {
    run("barrier", [&] { return group_->barrier(); });
  }

 private:
  template <class Start>
  void run(const char* what, Start start) {
    try {
      auto work = start();
      work->wait();
    } catch (const std::exception& e) {
      throw std::runtime_error("rank " + std::to_string(rank_) + "/" + std::to_string(world_) +
                               ": " + what + " failed (did another rank stop?): " + e.what());
    }
  }

  c10::intrusive_ptr<c10d::Store> store_;
  c10::intrusive_ptr<c10d::ProcessGroup> group_;
  std::string backend_;
  int rank_, world_;
};

}  // namespace

DistEnv DistEnv::from_environment() {
  DistEnv e;
  e.world_size = env_int("WORLD_SIZE", 1, 1);
  e.rank = env_int("RANK", 0, 0);
  e.local_rank = env_int("LOCAL_RANK", e.rank, 0);
  if (e.rank >= e.world_size)
    throw std::invalid_argument("environment variable RANK=" + std::to_string(e.rank) +
                                " must be below WORLD_SIZE=" + std::to_string(e.world_size));
  if (const char* a = std::getenv("MASTER_ADDR"); a && *a) e.master_addr = a;
  e.master_port = env_int("MASTER_PORT", e.master_port, 1);
  if (e.master_port > 65535)
    throw std::invalid_argument(
        "environment variable MASTER_PORT=" + std::to_string(e.master_port) + ": not a TCP port");
  return e;
}

void Communicator::average_gradients(const std::vector<at::Tensor>& grads, size_t bucket_bytes) {
  if (world_size() == 1) return;
  const double scale = 1.0 / world_size();
  bucketed(grads, bucket_bytes, [&](at::Tensor& flat) {
    std::vector<at::Tensor> one{flat};
    allreduce_sum(one);
    flat.mul_(scale);
  });
}

std::unique_ptr<Communicator> Communicator::create(const DistEnv& env, bool cuda,
                                                   std::chrono::milliseconds timeout) {
  if (env.world_size == 1) return std::make_unique<Single>();
  const std::string where = "rank " + std::to_string(env.rank) + "/" +
                            std::to_string(env.world_size) + " (MASTER_ADDR=" + env.master_addr +
                            " MASTER_PORT=" + std::to_string(env.master_port) + ")";
  try {
    c10d::TCPStoreOptions so;
    so.port = uint16_t(env.master_port);
    so.isServer = env.rank == 0;
    so.numWorkers = size_t(env.world_size);
    so.waitWorkers = true;
    so.timeout = timeout;
    auto store = c10::make_intrusive<c10d::TCPStore>(env.master_addr, so);
    if (cuda) {
#if PMP_WITH_NCCL
      auto o = c10d::ProcessGroupNCCL::Options::create();
      o->timeout = timeout;
      auto pg = c10::make_intrusive<c10d::ProcessGroupNCCL>(store, env.rank, env.world_size, o);
      return std::make_unique<ProcessGroupCommunicator>(store, pg, "nccl", env.rank,
                                                        env.world_size);
#else
      throw std::invalid_argument(
          "this LibTorch has no NCCL: multi-process CUDA training is "
          "unavailable (use --device cpu)");
#endif
    }
    auto o = c10d::ProcessGroupGloo::Options::create(timeout);
    const char* ifname = std::getenv("GLOO_SOCKET_IFNAME");
    if (ifname && *ifname)
      o->devices.push_back(c10d::ProcessGroupGloo::createDeviceForInterface(ifname));
    else if (env.master_addr == "127.0.0.1" || env.master_addr == "localhost")
      o->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1"));
    else
      o->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
    o->threads = 2;
    auto pg = c10::make_intrusive<c10d::ProcessGroupGloo>(store, env.rank, env.world_size, o);
    return std::make_unique<ProcessGroupCommunicator>(store, pg, "gloo", env.rank, env.world_size);
  } catch (const std::invalid_argument&) {
    throw;
  } catch (const std::exception& e) {
    throw std::runtime_error(where + ": cannot join the job: " + e.what());
  }
}

int free_local_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) throw std::runtime_error("cannot create a socket to find a free port");
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof a;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0) {
    ::close(fd);
    throw std::runtime_error("cannot bind a loopback socket to find a free port");
  }
  ::close(fd);
  return ntohs(a.sin_port);
}

}  // namespace pmp::train
