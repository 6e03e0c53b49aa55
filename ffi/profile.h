// libtorch's operator profiler for `radarmoseve bench --profile`, for `src/bench.rs`. No
// call lets a C++ exception out.
#pragma once

#ifdef __cplusplus
extern "C" {
#endif

// Starts the profiler; its trace goes to `path` when it ends. NULL on failure (a profiler
// already running, say), with the reason in rmp_last_error.
void *rmp_profile_begin(const char *path);
// Stops the profiler and writes the trace (0), or -1 with the reason in rmp_last_error.
int rmp_profile_end(void *profile);
const char *rmp_last_error(void);

#ifdef __cplusplus
}
#endif
