//! Neighbour search: farthest point sampling, kNN, dilated kNN and ball query.
//!
//! Three backends share one interface and return identical int64 indices: `torch`
//! (libtorch ops, any device, traceable), `rust` (threaded CPU) and `native` (C++ kernels
//! from `ffi/`); `auto` picks per call by the tensors' device. All follow the tie rule of the authors' code: candidates in ascending
//! squared distance, exact ties broken by the lower index (a stable sort), with squared
//! distances summed as dx*dx + dy*dy + dz*dz in float32.

mod cpu;
mod native;
mod torch_ops;

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

pub use native::AVAILABLE as NATIVE_AVAILABLE;

/// Where farthest point sampling starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum FpsStart {
    /// A uniformly random point per batch element and call, as the reference does.
    Random,
    /// Index 0: deterministic, used by export and the golden checks.
    First,
}

/// Which implementation of the neighbour search the model uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum NeighbourBackend {
    /// The default: `native` for tensors on the CPU (`rust` where the C++ kernels were not
    /// built), `torch` on any other device. On the CPU the libtorch ops cost thousands of
    /// small op calls a frame (FPS is a loop of one step per sampled point), the kernels none.
    Auto,
    /// libtorch ops: any device, traceable.
    Torch,
    /// Threaded Rust on the CPU.
    Rust,
    /// C++ kernels from `ffi/`.
    Native,
}

/// One neighbour-search setting, shared by every layer of a model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NeighbourSearch {
    pub backend: NeighbourBackend,
    pub fps_start: FpsStart,
}

/// The kinds of sorted-column queries: kNN keeps the K nearest, dilated kNN every second
/// one of the 2K nearest.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Columns {
    pub limit: i64,
    pub step: i64,
}

impl Columns {
    pub fn width(self, m: i64) -> i64 {
        let keep = m.min(self.limit);
        (keep + self.step - 1) / self.step
    }
}

impl NeighbourSearch {
    pub fn new(backend: NeighbourBackend, fps_start: FpsStart) -> Self {
        NeighbourSearch { backend, fps_start }
    }

    /// The backend that actually runs on tensors of `device`: `auto` resolved, and `native`
    /// falling back to `rust` where the C++ kernels were not built.
    pub fn effective_backend(&self, device: Device) -> NeighbourBackend {
        match self.backend {
            NeighbourBackend::Auto if device != Device::Cpu => NeighbourBackend::Torch,
            NeighbourBackend::Auto | NeighbourBackend::Native if !NATIVE_AVAILABLE => NeighbourBackend::Rust,
            NeighbourBackend::Auto => NeighbourBackend::Native,
            b => b,
        }
    }

    /// Farthest point sampling of `s` indices per batch element of `xyz` (`B×N×3`): `B×S`.
    pub fn fps(&self, xyz: &Tensor, s: i64) -> Tensor {
        let (b, n, _) = xyz.size3().expect("fps expects B×N×3");
        assert!(s <= n, "fps: cannot sample {s} of {n} points");
        let starts = match self.fps_start {
            FpsStart::First => vec![0i64; b as usize],
            FpsStart::Random => {
                Vec::<i64>::try_from(Tensor::randint(n, [b], (Kind::Int64, Device::Cpu))).expect("int64 starts")
            }
        };
        match self.effective_backend(xyz.device()) {
            NeighbourBackend::Torch => torch_ops::fps(&as_f32(xyz), s, &starts),
            backend => on_cpu(xyz, |x| cpu::fps(backend, x, b, n, s, &starts), [b, s]),
        }
    }

    /// The `k` nearest of `p` (`B×M×3`) for each query of `q` (`B×Q×3`): `B×Q×min(M,k)`.
    pub fn knn(&self, q: &Tensor, p: &Tensor, k: i64) -> Tensor {
        self.sorted_columns(q, p, Columns { limit: k, step: 1 })
    }

    /// Scenario attention's dilated kNN: sorted columns 0, 2, 4, … below 2k.
    pub fn dilated_knn(&self, q: &Tensor, p: &Tensor, k: i64) -> Tensor {
        self.sorted_columns(q, p, Columns { limit: 2 * k, step: 2 })
    }

    /// Object attention's ball query: the first `k` indices (ascending) within `radius`,
    /// padded with the first one: always `B×Q×k`.
    pub fn ball_query(&self, q: &Tensor, p: &Tensor, radius: f64, k: i64) -> Tensor {
        let (b, nq, _) = shapes(q, p);
        let r2 = (radius * radius) as f32;
        match self.effective_backend(q.device()) {
            NeighbourBackend::Torch => torch_ops::ball_query(&as_f32(q), &as_f32(p), r2, k),
            backend => on_cpu2(q, p, |c| c.ball_query(backend, r2, k as usize), [b, nq, k]),
        }
    }

    fn sorted_columns(&self, q: &Tensor, p: &Tensor, cols: Columns) -> Tensor {
        let (b, nq, m) = shapes(q, p);
        match self.effective_backend(q.device()) {
            NeighbourBackend::Torch => torch_ops::sorted_columns(&as_f32(q), &as_f32(p), cols),
            backend => on_cpu2(q, p, |c| c.sorted_columns(backend, cols), [b, nq, cols.width(m)]),
        }
    }
}

/// Squared distances `B×Q×M` in the shared rounding order.
pub fn square_distance(q: &Tensor, p: &Tensor) -> Tensor {
    torch_ops::square_distance(q, p)
}

fn shapes(q: &Tensor, p: &Tensor) -> (i64, i64, i64) {
    let (b, nq, _) = q.size3().expect("queries must be B×Q×3");
    let (bp, m, _) = p.size3().expect("points must be B×M×3");
    assert_eq!(b, bp, "queries and points have different batch sizes");
    (b, nq, m)
}

fn as_f32(t: &Tensor) -> Tensor {
    t.to_kind(Kind::Float)
}

/// A host copy of `t`'s values in float32. A float32 CPU tensor, the usual case, is read in
/// place: no op calls (a stream frame makes dozens of these).
fn host_f32(t: &Tensor) -> Vec<f32> {
    let t = if t.device() == Device::Cpu && t.kind() == Kind::Float {
        t.shallow_clone()
    } else {
        t.detach().to_device(Device::Cpu).to_kind(Kind::Float)
    };
    let n = t.numel();
    let mut out = vec![0f32; n];
    t.copy_data(&mut out, n);
    out
}

fn to_index_tensor(out: Vec<i64>, shape: &[i64], device: Device) -> Tensor {
    let t = Tensor::from_slice(&out).view(shape);
    if device == Device::Cpu {
        t
    } else {
        t.to_device(device)
    }
}

fn on_cpu<const R: usize>(x: &Tensor, f: impl FnOnce(&[f32]) -> Vec<i64>, shape: [i64; R]) -> Tensor {
    to_index_tensor(f(&host_f32(x)), &shape, x.device())
}

/// Runs a CPU query kernel on host copies of `q` and `p`; the indices go back to `q`'s device.
fn on_cpu2<const R: usize>(
    q: &Tensor,
    p: &Tensor,
    f: impl FnOnce(&cpu::Clouds) -> Vec<i64>,
    shape: [i64; R],
) -> Tensor {
    let (b, nq, m) = shapes(q, p);
    let (qv, pv) = (host_f32(q), host_f32(p));
    let clouds = cpu::Clouds { q: &qv, p: &pv, b: b as usize, nq: nq as usize, m: m as usize };
    to_index_tensor(f(&clouds), &shape, q.device())
}
