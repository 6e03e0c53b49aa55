//! The fused attention kernel (`ffi/ops.cpp`) against libtorch's ops and autograd, and the
//! tensor facts the shim reads.

mod common;

use common::rel_err;
use radarmoseve::ops::{self, softmax_weighted_sum};
use tch::{Device, Kind, Tensor};

/// (r, a, ∂loss/∂logits, ∂loss/∂values) for a loss that weights r and, when `through_map`,
/// the attention map too, so that both incoming gradients of the kernel are exercised.
fn run(logits: &Tensor, values: &Tensor, weights: (&Tensor, &Tensor), through_map: bool, fused: bool) -> [Tensor; 4] {
    let l = logits.detach().set_requires_grad(true);
    let v = values.detach().set_requires_grad(true);
    // The kernel takes fresh logits (the libtorch path scales them in place).
    let (r, a) = softmax_weighted_sum(&l * 1.0, &(&v * 1.0), 4.0, fused, true);
    let a = a.expect("the map, asked for");
    let mut loss = (&r * weights.0).sum(Kind::Float);
    if through_map {
        loss += (&a * weights.1).sum(Kind::Float);
    }
    loss.backward();
    [r.detach(), a.detach(), l.grad(), v.grad()]
}

/// Runs `f` under each path of the fused kernels this CPU has (the portable one always, the
/// AVX-512 one where it has AVX512-BF16), one test at a time, as the path is the process's;
/// then puts back the path chosen at load.
fn on_each_path(f: impl Fn(&str)) {
    static PATH: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _held = PATH.lock().unwrap_or_else(|e| e.into_inner());
    let chosen = ops::kernel_path().expect("the kernels were built");
    for path in ["portable", "avx512_bf16"] {
        if ops::set_kernel_path(path) {
            f(path);
        } else {
            // A CPU feature, not a tool to install: said, not counted as a skip.
            eprintln!("kernel path {path}: this CPU lacks it, not checked here");
        }
    }
    assert!(ops::set_kernel_path(&chosen));
}

fn check(kind: Kind, (b, n, k, d): (i64, i64, i64, i64), bound: f64) {
    tch::manual_seed(11);
    let opts = (Kind::Float, Device::Cpu);
    // Logits of a few units: the softmax is neither uniform nor one-hot.
    let logits = (Tensor::randn([b, n, k, d], opts) * 8.0).to_kind(kind);
    let values = Tensor::randn([b, n, k, d], opts).to_kind(kind);
    let wr = Tensor::randn([b, n, d], opts).to_kind(kind);
    let wa = Tensor::randn([b, n, k, d], opts).to_kind(kind);
    for through_map in [false, true] {
        let fused = run(&logits, &values, (&wr, &wa), through_map, true);
        let torch = run(&logits, &values, (&wr, &wa), through_map, false);
        for (name, f, t) in
            ["r", "a", "grad logits", "grad values"].iter().zip(&fused).zip(&torch).map(|((n, f), t)| (n, f, t))
        {
            assert_eq!(f.kind(), kind, "{name}: dtype");
            let e = rel_err(f, t);
            eprintln!("{kind:?} {:?} through_map {through_map}: {name} rel err {e:.2e}", (b, n, k, d));
            assert!(e <= bound, "{kind:?} {:?} through_map {through_map}: {name} rel err {e} > {bound}", (b, n, k, d));
        }
    }
}

#[test]
fn fused_softmax_weighted_sum_matches_libtorch_forward_and_backward() {
    if !common::shim_built(ops::FUSED, "the fused attention kernels (ffi/ops.cpp)") {
        return;
    }
    on_each_path(|path| {
        eprintln!("path {path}");
        // An odd channel count (no whole vector registers) and the paper's K = 16, D = 512.
        for shape in [(2, 5, 7, 19), (1, 8, 16, 512)] {
            check(Kind::Float, shape, 1e-6);
            // bf16 inputs and outputs, float32 inside: within a few bf16 roundings (2^-9 each).
            check(Kind::BFloat16, shape, 1e-2);
        }
        // More neighbours than the AVX-512 path holds in registers take the portable one.
        check(Kind::Float, (1, 2, 70, 16), 1e-6);
        // Without gradients and without the map asked for, none is written, and the sum is
        // the same to the bit.
        for kind in [Kind::Float, Kind::BFloat16] {
            let l = (Tensor::randn([1, 6, 16, 40], (Kind::Float, Device::Cpu)) * 4.0).to_kind(kind);
            let v = Tensor::randn([1, 6, 16, 40], (Kind::Float, Device::Cpu)).to_kind(kind);
            let (with, map) = tch::no_grad(|| softmax_weighted_sum(&l * 1.0, &v, 4.0, true, true));
            let (without, none) = tch::no_grad(|| softmax_weighted_sum(&l * 1.0, &v, 4.0, true, false));
            assert!(map.is_some() && none.is_none(), "{path} {kind:?}: the map only where asked");
            assert!(with.equal(&without), "{path} {kind:?}: the same weighted sum");
            // A pass that records gradients keeps the map for backward, and returns it.
            let lg = (&l * 1.0).set_requires_grad(true);
            assert!(softmax_weighted_sum(&lg * 1.0, &v, 4.0, true, false).1.is_some());
        }
    });
}

#[test]
fn dtypes_the_kernel_lacks_take_libtorchs_ops() {
    let x = Tensor::randn([1, 2, 3, 4], (Kind::Double, Device::Cpu));
    let (r, a) = softmax_weighted_sum(&x * 1.0, &x, 2.0, true, false);
    // libtorch's path always has the map.
    let a = a.expect("libtorch's map");
    let want = (&x / 2.0).softmax(-2, Kind::Double);
    assert!(a.allclose(&want, 1e-12, 1e-12, false), "float64 takes libtorch's path exactly");
    assert!(r.allclose(&(&want * &x).sum_dim_intlist(2, false, Kind::Double), 1e-12, 1e-12, false));
}

#[test]
fn version_counts_in_place_writes() {
    if !common::shim_built(ops::FUSED, "the tensor shim (ffi/ops.cpp)") {
        return;
    }
    let mut t = Tensor::zeros([3], (Kind::Float, Device::Cpu));
    let v0 = ops::version(&t).unwrap();
    let _ = t.g_add_scalar_(1.0);
    assert_eq!(ops::version(&t), Some(v0 + 1));
    let _ = (&t + 1.0).shallow_clone();
    assert_eq!(ops::version(&t), Some(v0 + 1), "an out-of-place op leaves it");
    assert_eq!(ops::grad_enabled(), Some(true));
    tch::no_grad(|| assert_eq!(ops::grad_enabled(), Some(false)));
}

/// What a Linear without gradients computes in bf16: the product rounded to bf16, then the
/// bias added and rounded once more (and the ReLU), with libtorch's ops. `linear` (addmm)
/// rounds once, after the bias.
fn frozen_bf16(x: &Tensor, lin: &radarmoseve::model::Linear, relu: bool) -> Tensor {
    let bf = |t: &Tensor| t.to_kind(Kind::BFloat16);
    let w = lin.weight.flatten(1, -1);
    let rows = bf(x).reshape([-1, *x.size().last().unwrap()]);
    let mut y = rows.mm(&bf(&w).tr());
    if let Some(b) = &lin.bias {
        y += bf(b);
    }
    let y = if relu { y.relu() } else { y };
    let mut shape = x.size();
    *shape.last_mut().unwrap() = w.size()[0];
    y.view(shape.as_slice())
}

#[test]
fn bf16_weight_cache_follows_writes_and_never_cuts_gradients() {
    use radarmoseve::config::Precision;
    use radarmoseve::model::layers::{with_precision, Linear};
    let vs = tch::nn::VarStore::new(Device::Cpu);
    tch::manual_seed(3);
    let lin = Linear::new(&vs.root(), 8, 4, true);
    let x = Tensor::randn([5, 8], (Kind::Float, Device::Cpu));
    let bf16 = |f: &dyn Fn() -> Tensor| with_precision(Precision::Bf16, f);
    // Inference: the cast is kept, and follows an in-place write of the weight.
    let first = tch::no_grad(|| bf16(&|| lin.forward(&x)));
    assert!(first.equal(&tch::no_grad(|| frozen_bf16(&x, &lin, false))));
    tch::no_grad(|| {
        let _ = lin.weight.shallow_clone().g_mul_scalar_(-2.0);
    });
    let after = tch::no_grad(|| bf16(&|| lin.forward(&x)));
    assert!(after.equal(&tch::no_grad(|| frozen_bf16(&x, &lin, false))), "the cast follows the write");
    assert!(!after.equal(&first));
    // Training right after: the product goes through autograd to the float32 weight.
    let y = bf16(&|| lin.forward(&x));
    y.to_kind(Kind::Float).sum(Kind::Float).backward();
    let g = lin.weight.grad();
    assert!(g.defined() && g.abs().sum(Kind::Float).double_value(&[]) > 0.0, "the weight gets a gradient");
}

#[test]
fn a_linear_without_gradients_computes_what_it_does_with_them() {
    use radarmoseve::config::Precision;
    use radarmoseve::model::layers::{with_precision, Linear};
    let vs = tch::nn::VarStore::new(Device::Cpu);
    tch::manual_seed(5);
    let layers = [
        ("bias", Linear::new(&(vs.root() / "a"), 8, 6, true)),
        ("no bias", Linear::new(&(vs.root() / "b"), 8, 6, false)),
        ("conv1x1", Linear::conv1x1(&(vs.root() / "c"), 8, 6)),
    ];
    let inputs =
        [Tensor::randn([5, 8], (Kind::Float, Device::Cpu)), Tensor::randn([2, 3, 4, 8], (Kind::Float, Device::Cpu))];
    on_each_path(|path| {
        for precision in [Precision::F32, Precision::Bf16] {
            for (name, lin) in &layers {
                for x in &inputs {
                    for relu in [false, true] {
                        let apply =
                            || with_precision(precision, || if relu { lin.forward_relu(x) } else { lin.forward(x) });
                        // With gradients: `linear`, through autograd; without: the cached
                        // weight, and the bias and ReLU in one pass.
                        let trained = apply().detach();
                        let frozen = tch::no_grad(apply);
                        let label = format!("{path}: {name}, {precision:?}, {:?}, relu {relu}", x.size());
                        assert_eq!(frozen.size(), trained.size(), "{label}");
                        assert_eq!(frozen.kind(), trained.kind(), "{label}");
                        match (&lin.bias, precision) {
                            // In float32 (or without a bias) the bias is added to the exact
                            // float32 accumulators either way: the same bits.
                            (None, _) | (_, Precision::F32) => {
                                assert!(frozen.equal(&trained), "{label}: {frozen} {trained}")
                            }
                            (Some(b), _) => {
                                assert!(frozen.equal(&tch::no_grad(|| frozen_bf16(x, lin, relu))), "{label}");
                                // One more rounding, of the product before the bias: half a bf16
                                // step (2^-9 relative) of |x·W| ≤ |y| + |b| more than `linear`'s.
                                let (f, t) = (frozen.to_kind(Kind::Float), trained.to_kind(Kind::Float));
                                let b = b.to_kind(Kind::BFloat16).to_kind(Kind::Float);
                                let bound = (t.abs() * 2.0 + b.abs()) * 2f64.powi(-8);
                                assert!(bool::try_from((f - &t).abs().le_tensor(&bound).all()).unwrap(), "{label}");
                            }
                        }
                    }
                }
            }
        }
    });
    // The cached float32 weight follows an in-place write, as the bf16 cast does.
    let (_, lin) = &layers[0];
    let before = tch::no_grad(|| lin.forward(&inputs[0]));
    tch::no_grad(|| {
        let _ = lin.weight.shallow_clone().g_mul_scalar_(-2.0);
    });
    let after = tch::no_grad(|| lin.forward(&inputs[0]));
    assert!(after.equal(&lin.forward(&inputs[0]).detach()) && !after.equal(&before), "the cache follows the write");
}

#[test]
fn a_batchnorm_folds_into_its_linear_outside_training() {
    use radarmoseve::model::{BatchNorm, BnSettings, Linear, Mode};
    let vs = tch::nn::VarStore::new(Device::Cpu);
    tch::manual_seed(9);
    let lin = Linear::conv1x1(&(vs.root() / "conv"), 8, 6);
    let bn = BatchNorm::new(&(vs.root() / "bn"), 6, &BnSettings::new(0.1));
    // Statistics and an affine map far from the identity, so that a missing fold shows.
    let vars = vs.variables();
    tch::no_grad(|| {
        for (name, lo, hi) in [("bn.weight", 0.5, 2.0), ("bn.bias", -1.0, 1.0), ("bn.running_mean", -0.5, 0.5)] {
            let _ = vars[name].shallow_clone().uniform_(lo, hi);
        }
        let _ = vars["bn.running_var"].shallow_clone().uniform_(0.2, 3.0);
    });
    let x = Tensor::randn([2, 3, 4, 8], (Kind::Float, Device::Cpu));
    let unfolded = |mode: Mode| bn.forward(&lin.forward(&x), mode).relu();
    let eval = Mode::eval();
    let folded = tch::no_grad(|| lin.forward_bn_relu(&x, &bn, eval));
    let want = unfolded(eval).detach();
    assert_eq!(folded.size(), want.size());
    assert!(rel_err(&folded, &want) < 1e-6, "folded {}", rel_err(&folded, &want));
    assert!(want.gt(0.0).any().int64_value(&[]) == 1 && want.eq(0.0).any().int64_value(&[]) == 1, "ReLU both ways");
    // With gradients it is the layers themselves, to the bit.
    assert!(lin.forward_bn_relu(&x, &bn, eval).detach().equal(&want));
    // The fold follows a change of the statistics (training updates them in place).
    tch::no_grad(|| {
        let _ = vars["bn.running_var"].shallow_clone().g_mul_scalar_(4.0);
    });
    let refolded = tch::no_grad(|| lin.forward_bn_relu(&x, &bn, eval));
    assert!(rel_err(&refolded, &unfolded(eval).detach()) < 1e-6, "the fold follows the write");
    assert!(!refolded.equal(&folded));
    // Training mode normalises by the batch's statistics: never folded.
    let train = Mode { train: true, dropout: 0.0, fused: true, maps: false };
    let trained = tch::no_grad(|| lin.forward_bn_relu(&x, &bn, train));
    assert!(rel_err(&trained, &tch::no_grad(|| bn.forward(&lin.forward(&x), train).relu())) < 1e-6);
}

/// (qk, vp, ∂q, ∂keys, ∂values, ∂pos) of a loss over both outputs, or over qk alone.
fn run_relative(inputs: &[Tensor; 4], idx: &Tensor, w: (&Tensor, &Tensor), both: bool, fused: bool) -> Vec<Tensor> {
    let leaves: Vec<Tensor> = inputs.iter().map(|t| t.detach().set_requires_grad(true)).collect();
    let fresh: Vec<Tensor> = leaves.iter().map(|t| t * 1.0).collect();
    let (qk, vp) = ops::relative_features(&fresh[0], (&fresh[1], &fresh[2]), idx, &fresh[3], fused);
    let mut loss = (&qk * w.0).sum(Kind::Float);
    if both {
        loss += (&vp * w.1).sum(Kind::Float);
    }
    loss.backward();
    let mut out = vec![qk.detach(), vp.detach()];
    out.extend(leaves.iter().map(Tensor::grad));
    out
}

#[test]
fn fused_relative_features_match_libtorch_forward_and_backward() {
    if !common::shim_built(ops::FUSED, "the fused attention kernels (ffi/ops.cpp)") {
        return;
    }
    on_each_path(|path| {
        let (b, n, m, k, d) = (2, 6, 9, 5, 19);
        tch::manual_seed(12);
        let opts = (Kind::Float, Device::Cpu);
        // Repeated neighbours, as a ball query pads with its first: their gradients add up.
        let idx = Tensor::randint(m, [b, n, k], (Kind::Int64, Device::Cpu));
        for kind in [Kind::Float, Kind::BFloat16] {
            let shapes: [&[i64]; 4] = [&[b, n, d], &[b, m, d], &[b, m, d], &[b, n, k, d]];
            let inputs = shapes.map(|s| Tensor::randn(s, opts).to_kind(kind));
            let w = (Tensor::randn([b, n, k, d], opts).to_kind(kind), Tensor::randn([b, n, k, d], opts).to_kind(kind));
            // f32 sums in libtorch's order: equal; bf16 rounds once where libtorch rounds twice.
            let bound = if kind == Kind::Float { 1e-6 } else { 1e-2 };
            for both in [true, false] {
                let fused = run_relative(&inputs, &idx, (&w.0, &w.1), both, true);
                let torch = run_relative(&inputs, &idx, (&w.0, &w.1), both, false);
                let names = ["qk", "vp", "grad q", "grad keys", "grad values", "grad pos"];
                for ((name, f), t) in names.iter().zip(&fused).zip(&torch) {
                    // Without a loss over vp the values get no gradient on either path.
                    assert_eq!(f.defined(), t.defined(), "{kind:?} both {both}: {name} defined");
                    if !t.defined() {
                        continue;
                    }
                    let (f, t) = (f.to_kind(Kind::Float), t.to_kind(Kind::Float));
                    let e = rel_err(&f, &t);
                    eprintln!("{path} {kind:?} both {both}: {name} rel err {e:.2e}");
                    assert!(e <= bound, "{path} {kind:?} both {both}: {name} rel err {e} > {bound}");
                }
            }
        }
    });
}

#[test]
fn neighbour_offsets_match_libtorchs_gather_subtraction_and_cast() {
    use radarmoseve::ops::{gather, offsets, Offset};
    tch::manual_seed(11);
    let (b, n, m, k) = (2, 5, 7, 4);
    let q = Tensor::randn([b, n, 3], (Kind::Float, Device::Cpu)) * 40.0;
    let p = Tensor::randn([b, m, 3], (Kind::Float, Device::Cpu)) * 40.0;
    let idx = Tensor::randint(m, [b, n, k], (Kind::Int64, Device::Cpu));
    for kind in [Kind::Float, Kind::BFloat16] {
        for way in [Offset::FromNeighbour, Offset::ToNeighbour] {
            let want = match way {
                Offset::FromNeighbour => q.unsqueeze(2) - gather(&p, &idx),
                Offset::ToNeighbour => gather(&p, &idx) - q.unsqueeze(2),
            }
            .to_kind(kind);
            let got = offsets(&q, &p, &idx, kind, way);
            assert_eq!(got.kind(), kind);
            assert!(got.equal(&want), "{kind:?} {way:?}: {got} {want}");
        }
    }
    // Positions that take a gradient go through libtorch's ops, and get it.
    let qg = q.copy().set_requires_grad(true);
    let d = offsets(&qg, &p, &idx, Kind::Float, Offset::ToNeighbour);
    d.sum(Kind::Float).backward();
    assert!(qg.grad().equal(&Tensor::full([b, n, 3], -(k as f64), (Kind::Float, Device::Cpu))));
}

/// Relative Frobenius error of `a` against `b`.
fn frob(a: &Tensor, b: &Tensor) -> f64 {
    let d = (a.to_kind(Kind::Float) - b.to_kind(Kind::Float)).norm().double_value(&[]);
    d / b.to_kind(Kind::Float).norm().double_value(&[])
}

#[test]
fn int8_linears_stay_within_quantization_error_of_float32_and_follow_writes() {
    use radarmoseve::config::Precision;
    use radarmoseve::model::layers::{with_precision, Linear};
    use radarmoseve::model::{BatchNorm, BnSettings, Mode};
    if !common::shim_built(ops::FUSED, "the fused kernels with the int8 Linear (ffi/ops.cpp)") {
        return;
    }
    let vs = tch::nn::VarStore::new(Device::Cpu);
    tch::manual_seed(21);
    let lin = Linear::new(&(vs.root() / "a"), 64, 48, true);
    let conv = Linear::conv1x1(&(vs.root() / "c"), 64, 48);
    let bn = BatchNorm::new(&(vs.root() / "bn"), 48, &BnSettings::new(0.1));
    tch::no_grad(|| {
        let _ = vs.variables()["bn.running_var"].shallow_clone().uniform_(0.2, 3.0);
    });
    let x = Tensor::randn([3, 40, 64], (Kind::Float, Device::Cpu));
    let int8 = |f: &dyn Fn() -> Tensor| tch::no_grad(|| with_precision(Precision::Int8, f));
    let float = |f: &dyn Fn() -> Tensor| tch::no_grad(|| with_precision(Precision::F32, f));
    let eval = Mode::eval();
    let cases: [(&str, &dyn Fn() -> Tensor); 3] = [
        ("linear", &|| lin.forward(&x)),
        ("linear + relu", &|| lin.forward_relu(&x)),
        ("conv + folded batchnorm + relu", &|| conv.forward_bn_relu(&x, &bn, eval)),
    ];
    for (name, f) in cases {
        let (q, want) = (int8(f), float(f));
        assert_eq!((q.size(), q.kind()), (want.size(), Kind::Float), "{name}");
        // 8-bit weights per output channel and 8-bit inputs per call: about 1 % here.
        let e = frob(&q, &want);
        eprintln!("int8 {name}: relative error {e:.2e}");
        assert!(e < 3e-2, "{name}: int8 off float32 by {e}");
        assert!(e > 1e-5, "{name}: int8 equals float32 ({e}): not quantized");
    }
    assert!(int8(&|| lin.forward_relu(&x)).min().double_value(&[]) >= 0.0, "the ReLU applies");
    // The packed weight follows an in-place write, as the float caches do.
    let before = int8(&|| lin.forward(&x));
    tch::no_grad(|| {
        let _ = lin.weight.shallow_clone().g_mul_scalar_(-2.0);
    });
    let after = int8(&|| lin.forward(&x));
    assert!(frob(&after, &float(&|| lin.forward(&x))) < 3e-2, "repacked after the write");
    assert!(frob(&after, &before) > 0.5, "the write changed the output");
    // A pass that records gradients keeps float32 products (training refuses int8).
    let trained = with_precision(Precision::Int8, || lin.forward(&x));
    assert!(trained.requires_grad() && trained.detach().equal(&lin.forward(&x).detach()));
}

#[test]
fn training_in_int8_is_refused_by_name() {
    let dir = common::tmpdir("int8-train");
    let data = common::synth(&dir, 40, 3);
    let out = std::process::Command::new(common::bin())
        .args(["pipeline", "--config", concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml")])
        .arg(format!("data_path={}", data.display()))
        .arg(format!("train.out_dir={}", dir.join("runs").display()))
        .arg("precision=int8")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "int8 training ran: {err}");
    assert!(err.contains("precision: int8 is for inference only"), "{err}");
}

#[test]
fn parallel_for_runs_every_item_once_on_the_pool_and_raises_a_bodys_panic() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    if !common::shim_built(ops::FUSED, "the intra-op pool's entry (ffi/ops.cpp)") {
        return;
    }
    let hits: Vec<AtomicUsize> = (0..1000).map(|_| AtomicUsize::new(0)).collect();
    assert!(ops::parallel_for(hits.len(), 7, &|i| {
        hits[i].fetch_add(1, Ordering::Relaxed);
    }));
    assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1), "each item exactly once");
    assert!(ops::parallel_for(0, 1, &|_| panic!("no items, no calls")));
    let caught = std::panic::catch_unwind(|| {
        ops::parallel_for(64, 1, &|i| assert!(i != 40, "item 40 fails"));
    });
    let message = caught.expect_err("the panic is raised again");
    let text = message
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| message.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_default();
    assert!(text.contains("item 40 fails"), "{text}");
}
