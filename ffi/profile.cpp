// libtorch's own operator profiler (the legacy RecordProfile), for `radarmoseve bench
// --profile`: every aten op with its start and duration, written as a Chrome trace.

#include <torch/csrc/autograd/profiler_legacy.h>

#include <exception>
#include <string>

extern "C" void *rmp_profile_begin(const char *path) {
  try {
    return new torch::autograd::profiler::RecordProfile(std::string(path));
  } catch (const std::exception &) {
    return nullptr;
  }
}

// Stops the profiler and writes the trace.
extern "C" void rmp_profile_end(void *profile) {
  delete static_cast<torch::autograd::profiler::RecordProfile *>(profile);
}
