// A C interface to PyTorch's own distributed engine (c10d): a TCPStore rendezvous, a
// process group with Gloo for CPU tensors (and NCCL for CUDA tensors where the build has
// it), and the few collectives data-parallel training needs.
//
// Tensors are tch's handles, which point at an `at::Tensor`. Every call returns 0 on
// success; on failure it returns -1 and `rmd_last_error` says why (the text of c10d's
// exception, e.g. a peer that closed its connection or a timeout).
#pragma once

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct rmd_group rmd_group;

// Connects to the store at host:port (rank 0 hosts it unless `agent_store`, where the
// launcher already does) and builds the process group. `prefix` namespaces the store's
// keys (torchrun's restart attempt). Returns NULL on failure.
rmd_group *rmd_group_new(const char *host, int port, int rank, int world, int agent_store, const char *prefix,
                         int64_t timeout_ms);
void rmd_group_free(rmd_group *g);

// Whether NCCL was compiled in (CUDA tensors then go through it).
int rmd_has_nccl(void);

// In place: the element-wise sum over all ranks.
int rmd_all_reduce_sum(rmd_group *g, void *tensor);
// In place: `root`'s values on every rank.
int rmd_broadcast(rmd_group *g, void *tensor, int root);
int rmd_barrier(rmd_group *g);
// The ranks' tensors stacked along a new first axis, differentiable (the gradient of each
// rank's input is the sum over ranks of the gradient of its slot). The result is a new
// tch handle, or NULL on failure.
void *rmd_all_gather_autograd(rmd_group *g, void *tensor);

const char *rmd_last_error(void);

#ifdef __cplusplus
}
#endif
