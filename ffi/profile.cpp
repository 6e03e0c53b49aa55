// libtorch's own operator profiler (the legacy RecordProfile), for `radarmoseve bench
// --profile`: every aten op with its start and duration, written as a Chrome trace.

#include <torch/csrc/autograd/profiler_legacy.h>

#include <string>

#include "guard.h"
#include "profile.h"

using torch::autograd::profiler::RecordProfile;

extern "C" void *rmp_profile_begin(const char *path) {
  return rm::guarded(static_cast<void *>(nullptr),
                     [&]() -> void * { return new RecordProfile(std::string(path)); });
}

// Stops the profiler and writes the trace.
extern "C" int rmp_profile_end(void *profile) {
  return rm::guarded(-1, [&] {
    delete static_cast<RecordProfile *>(profile);
    return 0;
  });
}

extern "C" const char *rmp_last_error(void) { return rm::last_error().c_str(); }
