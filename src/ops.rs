//! Tensor operations of the model: the neighbour gather, the attention's two fused steps
//! (`ffi/ops.cpp`, with libtorch's ops wherever the kernels do not apply), and what tch
//! does not expose of a tensor's autograd state.

use tch::{Kind, Tensor};

/// `x` (fresh and contiguous) in `shape`, as a tensor of its own to autograd rather than a
/// view of `x`: an in-place op on a view makes autograd rebuild the base's gradient
/// through `CopySlices` (a clone, a zero fill and a strided copy of the largest tensors
/// per op; about 7 % of a profiled paper-size EVE step). As `torch.matmul` reshapes its
/// output.
pub fn untracked_view(x: &Tensor, shape: &[i64]) -> Tensor {
    x.internal_unsafe_view(shape)
}

/// `x.reshape(shape)` at 1 op call where `x` is contiguous: the view that `reshape` would
/// dispatch to, without its own call (2 where `x` is not, as `reshape` copies).
pub fn reshaped(x: &Tensor, shape: &[i64]) -> Tensor {
    if x.is_contiguous() {
        x.view(shape)
    } else {
        x.reshape(shape)
    }
}

/// Gathers `t` (`B×M×C`) at `idx` (`B×S` or `B×S×K`): `B×S[×K]×C`. Differentiable in `t`.
/// Rows are picked with `index_select` over the flattened batch (about twice as fast as
/// `gather` on the CPU); the batch offsets derive from `idx` itself rather than from a
/// tensor made on a named device, so that traced graphs run on any device.
pub fn gather(t: &Tensor, idx: &Tensor) -> Tensor {
    let (b, m, c) = t.size3().expect("gather expects B×M×C");
    // One cloud (a stream frame) needs no offsets: 1 op rather than 8. A trace fixes the
    // batch size anyway, through the reshapes.
    let flat = if b == 1 {
        reshaped(idx, &[-1])
    } else {
        let rows = idx.reshape([b, -1]);
        let batch = rows.select(1, 0).ones_like().cumsum(0, Kind::Int64) - 1;
        (rows + batch.unsqueeze(1) * m).flatten(0, -1)
    };
    let mut shape = idx.size();
    shape.push(c);
    untracked_view(&reshaped(t, &[b * m, c]).index_select(0, &flat), &shape)
}

/// Whether the fused kernels were built.
pub const FUSED: bool = cfg!(fused_ops);

/// The attention's last step over `B×N×K×D` logits and values: the weights
/// `a = softmax_K(logits / temperature)` and the weighted sum `r = Σ_K a · values`
/// (`B×N×D`), returned as (r, a). The fused CPU kernel reads each query's K×D block once
/// forward and once backward, and without `map` in a pass that records no gradient does
/// not write the map (a third of its memory traffic), returning none; elsewhere (CUDA,
/// other dtypes, `fused: false`, and while tracing, so that exported graphs are plain
/// libtorch ops) the same as libtorch's ops, which scale the fresh `logits` in place.
pub fn softmax_weighted_sum(
    logits: Tensor,
    values: &Tensor,
    temperature: f64,
    fused: bool,
    map: bool,
) -> (Tensor, Option<Tensor>) {
    if fused && FUSED && sys::applies(&logits, values) {
        return sys::softmax_weighted_sum(&logits, values, 1.0 / temperature, map);
    }
    let mut a = logits;
    let _ = a.g_div_scalar_(temperature);
    // libtorch's CPU and CUDA softmax kernels accumulate bf16 in float32 and round the
    // output once: the float32 softmax, rounded, without converting the B×N×K×D map to
    // float32 and back.
    let a = a.softmax(-2, a.kind());
    let r = (&a * values).sum_dim_intlist(2, false, a.kind());
    (r, Some(a))
}

/// The attention's inputs over each query's neighbours: `q − keys[idx] + pos` and
/// `values[idx] + pos` (`B×N×K×D` each), from the query features `q` (`B×N×D`), the
/// neighbour-side `keys` and `values` (`B×M×D`), `idx` (`B×N×K`) and the position
/// encoding `pos` (`B×N×K×D`). The fused CPU kernel writes the two sums without
/// materialising the gathered keys and values; elsewhere, as for `softmax_weighted_sum`,
/// libtorch's ops.
pub fn relative_features(
    q: &Tensor,
    (keys, values): (&Tensor, &Tensor),
    idx: &Tensor,
    pos: &Tensor,
    fused: bool,
) -> (Tensor, Tensor) {
    if fused && FUSED && sys::relative_applies(q, keys, values, idx, pos) {
        return sys::relative_features(q, keys, values, idx, pos);
    }
    // In-place adds only touch fresh temporaries whose producers did not keep them for
    // backward (a difference, a gather), saving a pass of allocation over B×N×K×D.
    let mut qk = q.unsqueeze(2) - gather(keys, idx);
    let _ = qk.g_add_(pos);
    let mut vp = gather(values, idx);
    let _ = vp.g_add_(pos);
    (qk, vp)
}

/// Whether `bias_act` takes the product of `x` with the bias `b`: the kernel was built,
/// both are CPU tensors of one dtype (float32 or bf16), no gradient is recorded for them,
/// and no trace is being recorded.
pub fn bias_act_applies(x: &Tensor, b: &Tensor) -> bool {
    FUSED && sys::bias_act_applies(x, b)
}

/// `y + b`, then ReLU where `relu`, written over the fresh product `y` (`rows × C`) in one
/// pass; only where `bias_act_applies` to the product's input and `b`.
pub fn bias_act(mut y: Tensor, b: &Tensor, relu: bool) -> Tensor {
    sys::bias_act(&mut y, b, relu);
    y
}

/// Which way `offsets` points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offset {
    /// `q − p[idx]`: the attention's relative positions.
    FromNeighbour,
    /// `p[idx] − q`: a grouped neighbourhood around its centre.
    ToNeighbour,
}

/// The offsets (`B×N×K×3`) between the positions `q` (`B×N×3`) and their neighbours
/// `p[idx]` (`p` `B×M×3`, `idx` `B×N×K`), in `kind` (the products' dtype): each difference
/// computed in float32 and rounded once. The CPU kernel writes them straight in `kind`
/// from the rows where they lie; elsewhere (gradients through the positions, CUDA, a
/// trace) libtorch's gather, subtraction and cast, which give the same values.
pub fn offsets(q: &Tensor, p: &Tensor, idx: &Tensor, kind: Kind, way: Offset) -> Tensor {
    let bf16 = kind == Kind::BFloat16;
    if FUSED && (bf16 || kind == Kind::Float) && sys::offsets_applies(q, p, idx) {
        return sys::offsets(q, p, idx, bf16, way == Offset::FromNeighbour);
    }
    let d = match way {
        Offset::FromNeighbour => q.unsqueeze(2) - gather(p, idx),
        Offset::ToNeighbour => gather(p, idx) - q.unsqueeze(2),
    };
    if d.kind() == kind {
        d
    } else {
        d.to_kind(kind)
    }
}

/// A tensor's version counter, which every in-place write advances; None without the shim
/// or where it cannot be read.
pub fn version(t: &Tensor) -> Option<i64> {
    FUSED.then(|| sys::version(t)).flatten()
}

/// Whether autograd records operations on this thread; None without the shim.
pub fn grad_enabled() -> Option<bool> {
    FUSED.then(sys::grad_enabled)
}

/// A Linear's weight quantized to int8 per output channel and packed, with its float bias,
/// by libtorch's quantized engine (FBGEMM on x86): `forward` quantizes its float32 input
/// per call (dynamic quantization) and returns float32. CPU only, without gradients.
#[derive(Debug)]
pub struct Int8Linear(sys::Int8Handle);

impl Int8Linear {
    /// Packs `weight` (`c_out × c_in`) and `bias`; an error where the quantized engine
    /// refuses them or the shim was not built.
    pub fn pack(weight: &Tensor, bias: Option<&Tensor>) -> anyhow::Result<Self> {
        anyhow::ensure!(FUSED, "precision int8 needs the kernels of ffi/ops.cpp, which were not built");
        sys::int8_pack(weight, bias).map(Int8Linear)
    }

    /// `x · wᵀ + b`, then ReLU where `relu`, over the rows of float32 CPU `x` (`rows × c_in`).
    pub fn forward(&self, x: &Tensor, relu: bool) -> Tensor {
        sys::int8_forward(&self.0, x, relu)
    }
}

/// Runs `body(i)` for every i in `0..n` on libtorch's intra-op pool (the threads its ops
/// run on), `grain` items per task at least; false, running nothing, without the shim.
/// A panic in `body` is raised again here once the pool has finished.
pub fn parallel_for(n: usize, grain: usize, body: &(dyn Fn(usize) + Sync)) -> bool {
    FUSED && sys::parallel_for(n, grain, body)
}

/// The fused kernels' path: `avx512_bf16` (chosen where the CPU has AVX512-BF16) or
/// `portable`; None without the kernels.
pub fn kernel_path() -> Option<String> {
    FUSED.then(sys::kernel_path)
}

/// Switches the fused kernels to the path `name` (for the parity tests of each path);
/// false where this CPU or build lacks it.
pub fn set_kernel_path(name: &str) -> bool {
    FUSED && sys::set_kernel_path(name)
}

#[cfg(fused_ops)]
mod sys {
    use crate::ffi::ops::{self as ffi, Handle, Out};
    use tch::Tensor;

    fn ptr(t: &Tensor) -> Handle {
        t.as_ptr() as Handle
    }

    /// The two new tensors a kernel call handed over, which tch then owns and frees.
    /// Only an allocation failure makes a call fail: shapes and dtypes were checked.
    fn take_pair(what: &str, call: impl FnOnce(Out, Out) -> bool) -> (Tensor, Tensor) {
        let (mut x, mut y) = (std::ptr::null_mut(), std::ptr::null_mut());
        if !call(&mut x, &mut y) {
            panic!("{what} failed: {}", crate::ffi::last_error(ffi::rmo_last_error));
        }
        // SAFETY: on success both point at new at::Tensors that nothing else owns.
        unsafe { (Tensor::from_ptr(x as *mut _), Tensor::from_ptr(y as *mut _)) }
    }

    pub fn applies(l: &Tensor, v: &Tensor) -> bool {
        // SAFETY: tch's handles point at live at::Tensors for the call, which only reads them.
        unsafe { ffi::rmo_softmax_weighted_sum_applies(ptr(l), ptr(v)) }
    }

    pub fn softmax_weighted_sum(l: &Tensor, v: &Tensor, scale: f64, map: bool) -> (Tensor, Option<Tensor>) {
        let (mut r, mut a) = (std::ptr::null_mut(), std::ptr::null_mut());
        // SAFETY: live input handles, read only; `r` and `a` are slots for the outputs.
        if !unsafe { ffi::rmo_softmax_weighted_sum(ptr(l), ptr(v), scale, map, &mut r, &mut a) } {
            panic!("fused softmax and weighted sum failed: {}", crate::ffi::last_error(ffi::rmo_last_error));
        }
        // SAFETY: on success `r` points at a new at::Tensor, and `a` too unless it is null
        // (no map asked and none made); nothing else owns them.
        unsafe { (Tensor::from_ptr(r as *mut _), (!a.is_null()).then(|| Tensor::from_ptr(a as *mut _))) }
    }

    pub fn relative_applies(q: &Tensor, k: &Tensor, v: &Tensor, idx: &Tensor, p: &Tensor) -> bool {
        // SAFETY: live handles for the call, read only.
        unsafe { ffi::rmo_relative_applies(ptr(q), ptr(k), ptr(v), ptr(idx), ptr(p)) }
    }

    pub fn relative_features(q: &Tensor, k: &Tensor, v: &Tensor, idx: &Tensor, p: &Tensor) -> (Tensor, Tensor) {
        take_pair("fused relative features", |qk, vp| {
            // SAFETY: live input handles, read only; `qk` and `vp` are slots for the outputs.
            unsafe { ffi::rmo_relative_features(ptr(q), ptr(k), ptr(v), ptr(idx), ptr(p), qk, vp) }
        })
    }

    pub fn bias_act_applies(x: &Tensor, b: &Tensor) -> bool {
        // SAFETY: live handles for the call, read only.
        unsafe { ffi::rmo_bias_act_applies(ptr(x), ptr(b)) }
    }

    pub fn bias_act(y: &mut Tensor, b: &Tensor, relu: bool) {
        // SAFETY: `y` is a live handle the caller owns and lends mutably; `b` is read only.
        // Only an allocation failure or a caller's broken precondition makes it fail.
        if !unsafe { ffi::rmo_bias_act(y.as_mut_ptr() as *mut _, ptr(b), relu) } {
            panic!("bias kernel failed: {}", crate::ffi::last_error(ffi::rmo_last_error));
        }
    }

    pub fn offsets_applies(q: &Tensor, p: &Tensor, idx: &Tensor) -> bool {
        // SAFETY: live handles for the call, read only.
        unsafe { ffi::rmo_offsets_applies(ptr(q), ptr(p), ptr(idx)) }
    }

    pub fn offsets(q: &Tensor, p: &Tensor, idx: &Tensor, bf16: bool, query_first: bool) -> Tensor {
        let mut out = std::ptr::null_mut();
        // SAFETY: live input handles, read only; `out` is a slot for the new tensor.
        if !unsafe { ffi::rmo_offsets(ptr(q), ptr(p), ptr(idx), bf16, query_first, &mut out) } {
            panic!("neighbour offsets failed: {}", crate::ffi::last_error(ffi::rmo_last_error));
        }
        // SAFETY: on success `out` points at a new at::Tensor that nothing else owns.
        unsafe { Tensor::from_ptr(out as *mut _) }
    }

    /// None where the shim could not read it (an undefined tensor).
    pub fn version(t: &Tensor) -> Option<i64> {
        // SAFETY: a live handle, read only.
        let v = unsafe { ffi::rmo_version(ptr(t)) };
        (v >= 0).then_some(v)
    }

    pub fn grad_enabled() -> bool {
        // SAFETY: reads a thread-local flag.
        unsafe { ffi::rmo_grad_enabled() }
    }

    /// A packed int8 Linear the shim owns, freed on drop. The packed weight is read only
    /// after packing, so threads may share it.
    #[derive(Debug)]
    pub struct Int8Handle(std::ptr::NonNull<std::ffi::c_void>);

    // SAFETY: the packed parameters are immutable once made, and libtorch's quantized
    // linear reads them from any thread.
    unsafe impl Send for Int8Handle {}
    // SAFETY: as for Send: every use after packing only reads.
    unsafe impl Sync for Int8Handle {}

    impl Drop for Int8Handle {
        fn drop(&mut self) {
            // SAFETY: made by rmo_int8_prepack and freed once, here.
            unsafe { ffi::rmo_int8_free(self.0.as_ptr()) }
        }
    }

    pub fn int8_pack(w: &Tensor, b: Option<&Tensor>) -> anyhow::Result<Int8Handle> {
        // SAFETY: live handles, read only (a null bias is allowed).
        let raw = unsafe { ffi::rmo_int8_prepack(ptr(w), b.map_or(std::ptr::null(), ptr)) };
        std::ptr::NonNull::new(raw)
            .map(Int8Handle)
            .ok_or_else(|| anyhow::anyhow!("int8 Linear: {}", crate::ffi::last_error(ffi::rmo_last_error)))
    }

    pub fn int8_forward(l: &Int8Handle, x: &Tensor, relu: bool) -> Tensor {
        let mut out = std::ptr::null_mut();
        // SAFETY: a live packed Linear and input handle, read only; `out` is a slot.
        if !unsafe { ffi::rmo_int8_linear_forward(l.0.as_ptr(), ptr(x), relu, &mut out) } {
            panic!("int8 Linear failed: {}", crate::ffi::last_error(ffi::rmo_last_error));
        }
        // SAFETY: on success `out` points at a new at::Tensor that nothing else owns.
        unsafe { Tensor::from_ptr(out as *mut _) }
    }

    /// What the pool's threads call: the body and the first panic any of them raised.
    struct Task<'a> {
        body: &'a (dyn Fn(usize) + Sync),
        panic: std::sync::Mutex<Option<Box<dyn std::any::Any + Send>>>,
    }

    extern "C" fn run_range(ctx: *mut std::ffi::c_void, begin: i64, end: i64) {
        // SAFETY: `ctx` is the Task that parallel_for keeps alive until the pool returns.
        let task = unsafe { &*(ctx as *const Task) };
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            (begin as usize..end as usize).for_each(|i| (task.body)(i))
        }));
        if let Err(p) = caught {
            task.panic.lock().unwrap_or_else(|e| e.into_inner()).get_or_insert(p);
        }
    }

    pub fn parallel_for(n: usize, grain: usize, body: &(dyn Fn(usize) + Sync)) -> bool {
        let task = Task { body, panic: std::sync::Mutex::new(None) };
        // SAFETY: `task` outlives the call, which returns once every range has run;
        // `run_range` never unwinds (it catches panics).
        let ok = unsafe { ffi::rmo_parallel_for(n as i64, grain as i64, run_range, &task as *const Task as *mut _) };
        if let Some(p) = task.panic.into_inner().unwrap_or_else(|e| e.into_inner()) {
            std::panic::resume_unwind(p);
        }
        ok
    }

    pub fn kernel_path() -> String {
        // SAFETY: a static NUL-terminated string.
        unsafe { std::ffi::CStr::from_ptr(ffi::rmo_kernel_path()) }.to_string_lossy().into_owned()
    }

    pub fn set_kernel_path(name: &str) -> bool {
        let Ok(c) = std::ffi::CString::new(name) else { return false };
        // SAFETY: a NUL-terminated string that outlives the call, read only.
        unsafe { ffi::rmo_set_kernel_path(c.as_ptr()) }
    }
}

#[cfg(not(fused_ops))]
mod sys {
    use tch::Tensor;

    #[derive(Debug)]
    pub enum Int8Handle {}

    pub fn int8_pack(_: &Tensor, _: Option<&Tensor>) -> anyhow::Result<Int8Handle> {
        unreachable!("only packed where the shim was built")
    }
    pub fn int8_forward(l: &Int8Handle, _: &Tensor, _: bool) -> Tensor {
        match *l {}
    }

    pub fn applies(_: &Tensor, _: &Tensor) -> bool {
        false
    }
    pub fn relative_applies(_: &Tensor, _: &Tensor, _: &Tensor, _: &Tensor, _: &Tensor) -> bool {
        false
    }
    pub fn bias_act_applies(_: &Tensor, _: &Tensor) -> bool {
        false
    }
    pub fn bias_act(_: &mut Tensor, _: &Tensor, _: bool) {
        unreachable!("the fused kernels are used only where they were built")
    }
    pub fn offsets_applies(_: &Tensor, _: &Tensor, _: &Tensor) -> bool {
        false
    }
    pub fn offsets(_: &Tensor, _: &Tensor, _: &Tensor, _: bool, _: bool) -> Tensor {
        unreachable!("the fused kernels are used only where they were built")
    }
    pub fn softmax_weighted_sum(_: &Tensor, _: &Tensor, _: f64, _: bool) -> (Tensor, Option<Tensor>) {
        unreachable!("the fused kernels are used only where they were built")
    }
    pub fn relative_features(_: &Tensor, _: &Tensor, _: &Tensor, _: &Tensor, _: &Tensor) -> (Tensor, Tensor) {
        unreachable!("the fused kernels are used only where they were built")
    }
    pub fn version(_: &Tensor) -> Option<i64> {
        unreachable!("only asked where the shim was built")
    }
    pub fn grad_enabled() -> bool {
        unreachable!("only asked where the shim was built")
    }
    pub fn parallel_for(_: usize, _: usize, _: &(dyn Fn(usize) + Sync)) -> bool {
        unreachable!("only called where the shim was built")
    }
    pub fn kernel_path() -> String {
        unreachable!("only asked where the shim was built")
    }
    pub fn set_kernel_path(_: &str) -> bool {
        unreachable!("only asked where the shim was built")
    }
}
