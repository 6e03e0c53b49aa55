// The c10d shim behind `src/distributed`: libtorch's TCPStore, ProcessGroup, Gloo and
// (where compiled) NCCL, reached through a handful of C functions. Nothing here implements
// a protocol of its own; every byte on the wire is c10d's.

#include "distributed.h"
#include "guard.h"

#include <ATen/core/dispatch/Dispatcher.h>
#include <torch/csrc/distributed/c10d/GroupRegistry.hpp>
#include <torch/csrc/distributed/c10d/PrefixStore.hpp>
#include <torch/csrc/distributed/c10d/ProcessGroup.hpp>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#ifdef RMD_NCCL
#include <torch/csrc/distributed/c10d/ProcessGroupNCCL.hpp>
#endif

#include <c10/util/Logging.h>

#include <chrono>
#include <cstdlib>
#include <string>

struct rmd_group {
  c10::intrusive_ptr<c10d::ProcessGroup> pg;
  std::string name;
  int world;
  std::chrono::milliseconds timeout;
};

namespace {

// `f()` as a status: 0, or -1 with the reason in rm::last_error().
template <typename F>
int status(F &&f) {
  return rm::guarded(-1, [&] {
    f();
    return 0;
  });
}

at::Tensor &tensor(void *t) { return *static_cast<at::Tensor *>(t); }

bool is_loopback(const std::string &host) {
  return host == "localhost" || host.rfind("127.", 0) == 0 || host == "::1";
}

// Gloo's network device: the interface GLOO_SOCKET_IFNAME names (as torch.distributed
// reads it), the loopback address when the rendezvous is on this machine, otherwise the
// address this machine's hostname resolves to.
std::shared_ptr<gloo::transport::Device> gloo_device(const std::string &host) {
  if (const char *ifname = std::getenv("GLOO_SOCKET_IFNAME")) {
    return c10d::ProcessGroupGloo::createDeviceForInterface(ifname);
  }
  if (is_loopback(host)) {
    return c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1");
  }
  return c10d::ProcessGroupGloo::createDefaultDevice();
}

// c10d logs each retry and failure of the rendezvous with its C++ stack, which Rust reports
// once, in words. Quiet for the guard's life, unless TORCH_CPP_LOG_LEVEL asks for
// libtorch's own logging.
class QuietLog {
 public:
  QuietLog() : saved_(FLAGS_caffe2_log_level) {
    if (std::getenv("TORCH_CPP_LOG_LEVEL") == nullptr) {
      FLAGS_caffe2_log_level = 3;  // FATAL only
    }
  }
  ~QuietLog() { FLAGS_caffe2_log_level = saved_; }
  QuietLog(const QuietLog &) = delete;
  QuietLog &operator=(const QuietLog &) = delete;

 private:
  int saved_;
};

void wait(const c10::intrusive_ptr<c10d::Work> &work, std::chrono::milliseconds timeout) {
  work->wait(timeout);
}

}  // namespace

extern "C" const char *rmd_last_error(void) { return rm::last_error().c_str(); }

extern "C" int rmd_has_nccl(void) {
#ifdef RMD_NCCL
  return 1;
#else
  return 0;
#endif
}

extern "C" rmd_group *rmd_group_new(const char *host, int port, int rank, int world, int agent_store,
                                    const char *prefix, int64_t timeout_ms) {
  return rm::guarded(static_cast<rmd_group *>(nullptr), [&] {
    const QuietLog quiet;
    const std::chrono::milliseconds timeout(timeout_ms);
    c10d::TCPStoreOptions opts;
    opts.port = static_cast<uint16_t>(port);
    // torchrun's agent hosts the store itself (TORCHELASTIC_USE_AGENT_STORE); otherwise
    // rank 0 does, as torch.distributed's env:// rendezvous arranges it.
    opts.isServer = rank == 0 && !agent_store;
    opts.numWorkers = world;
    opts.timeout = timeout;
    opts.multiTenant = true;
    c10::intrusive_ptr<c10d::Store> store = c10::make_intrusive<c10d::TCPStore>(host, opts);
    store = c10::make_intrusive<c10d::PrefixStore>(prefix, store);

    auto pg = c10::make_intrusive<c10d::ProcessGroup>(store, rank, world);
    auto gloo_opts = c10d::ProcessGroupGloo::Options::create(timeout);
    gloo_opts->devices.push_back(gloo_device(host));
    auto gloo = c10::make_intrusive<c10d::ProcessGroupGloo>(
        c10::make_intrusive<c10d::PrefixStore>("cpu/", store), rank, world, gloo_opts);
    pg->setBackend(c10::DeviceType::CPU, c10d::ProcessGroup::BackendType::GLOO, gloo);
    pg->setDefaultBackend(c10d::ProcessGroup::BackendType::GLOO);
#ifdef RMD_NCCL
    // NCCL refuses to start without a GPU; CPU tensors need only Gloo.
    if (c10::cuda::device_count() > 0) {
      auto nccl_opts = c10d::ProcessGroupNCCL::Options::create();
      nccl_opts->timeout = timeout;
      auto nccl = c10::make_intrusive<c10d::ProcessGroupNCCL>(
          c10::make_intrusive<c10d::PrefixStore>("cuda/", store), rank, world, nccl_opts);
      pg->setBackend(c10::DeviceType::CUDA, c10d::ProcessGroup::BackendType::NCCL, nccl);
    }
#endif
    // The functional collectives (all_gather with autograd) find groups by name.
    const std::string name = std::string("radarmoseve:") + prefix;
    pg->setGroupName(name);
    c10d::register_process_group(name, pg);
    return new rmd_group{pg, name, world, timeout};
  });
}

extern "C" void rmd_group_free(rmd_group *g) {
  if (g == nullptr) return;
  status([&] {
    c10d::unregister_process_group(g->name);
    delete g;
  });
}

extern "C" int rmd_all_reduce_sum(rmd_group *g, void *t) {
  return status([&] {
    std::vector<at::Tensor> ts{tensor(t)};
    c10d::AllreduceOptions opts;
    opts.reduceOp = c10d::ReduceOp::SUM;
    wait(g->pg->allreduce(ts, opts), g->timeout);
  });
}

extern "C" int rmd_broadcast(rmd_group *g, void *t, int root) {
  return status([&] {
    std::vector<at::Tensor> ts{tensor(t)};
    c10d::BroadcastOptions opts;
    opts.rootRank = root;
    wait(g->pg->broadcast(ts, opts), g->timeout);
  });
}

extern "C" int rmd_barrier(rmd_group *g) {
  return status([&] { wait(g->pg->barrier(), g->timeout); });
}

extern "C" void *rmd_all_gather_autograd(rmd_group *g, void *t) {
  return rm::guarded(static_cast<void *>(nullptr), [&]() -> void * {
    static auto gather = c10::Dispatcher::singleton()
                             .findSchemaOrThrow("_c10d_functional_autograd::all_gather_into_tensor", "")
                             .typed<at::Tensor(const at::Tensor &, int64_t, const std::string &)>();
    static auto wait_tensor = c10::Dispatcher::singleton()
                                  .findSchemaOrThrow("_c10d_functional::wait_tensor", "")
                                  .typed<at::Tensor(const at::Tensor &)>();
    // A new leading axis, so that the ranks' slots stack rather than concatenate.
    at::Tensor gathered = gather.call(tensor(t).unsqueeze(0).contiguous(), g->world, g->name);
    return new at::Tensor(wait_tensor.call(gathered));
  });
}
