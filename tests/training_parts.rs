//! The trainer's parts checked against libtorch and against definitions: Adam, the
//! schedules, metrics and the RANSAC baseline.

use radarmoseve::baselines::threshold_moving;
use radarmoseve::egomotion::ransac_ego_velocity;
use radarmoseve::metrics::{EveMetrics, MosAccumulator};
use radarmoseve::train::optim::{step_decay, Adam};
use tch::nn::{Init, OptimizerConfig, VarStore};
use tch::{Device, Kind, Tensor};

fn loss(w: &Tensor, b: &Tensor, x: &Tensor) -> Tensor {
    (x.matmul(w) + b).tanh().square().sum(Kind::Float)
}

#[test]
fn adam_matches_libtorch_adam_with_l2_weight_decay() {
    tch::manual_seed(5);
    let x = Tensor::randn([16, 8], (Kind::Float, Device::Cpu));
    let make = || {
        let vs = VarStore::new(Device::Cpu);
        tch::manual_seed(6);
        let w = vs.root().var("w", &[8, 4], Init::Randn { mean: 0.0, stdev: 1.0 });
        let b = vs.root().var("b", &[4], Init::Randn { mean: 0.0, stdev: 1.0 });
        (vs, w, b)
    };
    let (vs_a, wa, ba) = make();
    let (vs_b, wb, bb) = make();
    // Tests share the torch RNG across threads: copy rather than rely on the seed.
    tch::no_grad(|| {
        wb.shallow_clone().copy_(&wa);
        bb.shallow_clone().copy_(&ba);
    });
    let mut ours = Adam::new(&vs_a, 1e-2);
    let mut theirs =
        tch::nn::Adam { beta1: 0.9, beta2: 0.999, wd: 1e-2, eps: 1e-8, amsgrad: false }.build(&vs_b, 0.05).unwrap();
    for step in 0..20 {
        let lr = if step < 10 { 0.05 } else { 0.025 };
        theirs.set_lr(lr);
        ours.zero_grad();
        loss(&wa, &ba, &x).backward();
        ours.step(lr);
        theirs.zero_grad();
        loss(&wb, &bb, &x).backward();
        theirs.step();
    }
    let rel = |a: &Tensor, b: &Tensor| (a - b).norm().double_value(&[]) / b.norm().double_value(&[]);
    assert!(rel(&wa, &wb) < 1e-5 && rel(&ba, &bb) < 1e-5, "w {} b {}", rel(&wa, &wb), rel(&ba, &bb));
    assert_eq!(ours.steps(), 20);
}

#[test]
fn adam_state_round_trips() {
    let make = || {
        let vs = VarStore::new(Device::Cpu);
        tch::manual_seed(1);
        let w = vs.root().var("w", &[3, 3], Init::Randn { mean: 0.0, stdev: 1.0 });
        (vs, w)
    };
    let x = Tensor::ones([2, 3], (Kind::Float, Device::Cpu));
    let (vs, w) = make();
    let mut a = Adam::new(&vs, 0.0);
    for _ in 0..3 {
        a.zero_grad();
        x.matmul(&w).square().sum(Kind::Float).backward();
        a.step(0.1);
    }
    let path = std::env::temp_dir().join(format!("radarmoseve-adam-{}.safetensors", std::process::id()));
    a.save(&path).unwrap();
    let (vs2, w2) = make();
    tch::no_grad(|| w2.shallow_clone().copy_(&w));
    let mut b = Adam::new(&vs2, 0.0);
    b.load(&path).unwrap();
    for (opt, w) in [(&mut a, &w), (&mut b, &w2)] {
        opt.zero_grad();
        x.matmul(w).square().sum(Kind::Float).backward();
        opt.step(0.1);
    }
    assert!(w.equal(&w2), "a restored optimizer continues identically");
}

#[test]
fn schedules_decay_by_steps_with_floors() {
    let lr: Vec<f64> = (0..70).map(|e| step_decay(1e-3, 0.5, 20, 1e-5, e)).collect();
    assert_eq!((lr[0], lr[19], lr[20], lr[40], lr[69]), (1e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4));
    assert_eq!(step_decay(1e-3, 0.5, 1, 1e-5, 30), 1e-5);
    let bn: Vec<f64> = (0..50).map(|e| step_decay(0.1, 0.5, 10, 0.01, e)).collect();
    assert_eq!((bn[0], bn[10], bn[20], bn[30], bn[49]), (0.1, 0.05, 0.025, 0.0125, 0.01));
}

#[test]
fn metrics_follow_the_definitions() {
    let m = EveMetrics::compute(&[1.0, 2.0, 3.0, 4.0], &[1.05, 2.2, 3.4, 5.0]);
    assert!((m.mae - 0.4125).abs() < 1e-6 && (m.mse - (0.0025 + 0.04 + 0.16 + 1.0) / 4.0).abs() < 1e-6);
    assert_eq!((m.precision_0_1, m.precision_0_3, m.precision_0_5), (0.25, 0.5, 0.75));

    let mut acc = MosAccumulator::default();
    // Frame 1: 2 TP moving, 1 FP, 1 FN, 4 TN. Frame 2: all static, predicted static.
    acc.add_frame(&[1, 1, 1, 0, 0, 0, 0, 0], &[1, 1, 0, 1, 0, 0, 0, 0]);
    acc.add_frame(&[0, 0], &[0, 0]);
    let r = acc.finish();
    // Per frame: moving IoU 2/4 then 1 (absent from both); static 4/6 then 1.
    assert!((r.iou_per_frame.moving - 0.75).abs() < 1e-9);
    assert!((r.iou_per_frame.static_ - (4.0 / 6.0 + 1.0) / 2.0).abs() < 1e-9);
    // Confusion: moving TP 2, FP 1, FN 1; static TP 6, FP 1, FN 1.
    assert!((r.iou_confusion.moving - 0.5).abs() < 1e-9 && (r.iou_confusion.static_ - 6.0 / 8.0).abs() < 1e-9);
    assert!((r.f1.moving - 4.0 / 6.0).abs() < 1e-9);
    assert!((r.accuracy.moving - 2.0 / 3.0).abs() < 1e-9 && (r.accuracy.static_ - 6.0 / 7.0).abs() < 1e-9);
    // Overall: 8 of the 10 points correct.
    assert!((r.overall_accuracy - 0.8).abs() < 1e-9);
    assert!(MosAccumulator::default().finish().iou_per_frame.mean.is_nan(), "no frames: undefined, not zero");
}

#[test]
fn ransac_recovers_the_speed_despite_a_moving_minority() {
    let mut rng = radarmoseve::rng::Rng::new(2);
    let speed = 7.5;
    let mut pts = Vec::new();
    for i in 0..200 {
        let (x, y) = (rng.uniform(-20.0, 20.0), rng.uniform(1.0, 60.0));
        let n = x.hypot(y);
        let mut v = -speed * y / n + 0.05 * rng.normal();
        if i % 3 == 0 {
            v += rng.uniform(2.0, 8.0); // a third of the points move
        }
        pts.push([x as f32, y as f32, 0.0, v as f32]);
    }
    let fit = ransac_ego_velocity(&pts, 0.2, 200, 1).unwrap();
    assert!((fit.forward_speed() - speed).abs() < 0.05, "{fit:?}");
    assert!(fit.inliers > 120 && fit.inliers < 150, "{fit:?}");
    assert_eq!(threshold_moving(&[0.1, -0.9, 0.5], 0.6), vec![0, 1, 0]);
}

#[test]
fn cpu_dropout_keeps_the_expected_share_scales_and_replays() {
    use radarmoseve::model::Mode;
    let x = Tensor::ones([1_000_000], (Kind::Float, Device::Cpu));
    let train = Mode { train: true, dropout: 0.2, fused: true, maps: false };
    tch::manual_seed(3);
    let a = train.dropout(x.shallow_clone());
    tch::manual_seed(3);
    let b = train.dropout(x.shallow_clone());
    assert!(a.equal(&b), "the same torch seed replays the mask");
    let kept = a.ne(0.0).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
    assert!((kept - 0.8).abs() < 0.003, "kept share {kept}");
    assert!((a.max().double_value(&[]) - 1.25).abs() < 1e-6, "kept values are scaled by 1 / (1 - p)");
    assert!((a.mean(Kind::Float).double_value(&[]) - 1.0).abs() < 0.005, "the expectation is preserved");
    assert!(Mode::eval().dropout(x.shallow_clone()).equal(&x));
    // Gradients flow through the kept entries only, scaled the same way.
    let w = Tensor::ones([1000], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let y = train.dropout(&w * 1.0);
    y.sum(Kind::Float).backward();
    assert!(w.grad().equal(&(y.detach())), "d(dropout)/dx equals the mask");
}

#[test]
fn icp_recovers_a_forward_displacement() {
    use radarmoseve::baselines::icp;
    let mut rng = radarmoseve::rng::Rng::new(4);
    // Static structure seen from t − a, then from t after the sensor moved 3 m forward.
    let prev: Vec<[f32; 4]> =
        (0..300).map(|_| [rng.uniform(-20.0, 20.0) as f32, rng.uniform(5.0, 60.0) as f32, 0.0, 0.0]).collect();
    let cur: Vec<[f32; 4]> = prev.iter().map(|p| [p[0], p[1] - 3.0, 0.0, 0.0]).collect();
    let fit = icp(&cur, &prev, 30, 5.0).unwrap();
    assert!((fit.translation[1] - 3.0).abs() < 0.05 && fit.translation[0].abs() < 0.05, "{:?}", fit.translation);
    assert!((fit.forward_speed(1.0) - 3.0).abs() < 0.05);
    assert!(fit.residuals.iter().all(|r| *r < 0.1));
}

/// A stage stops on its stop signal after the current batch, with nothing saved as a
/// finished epoch, and a stage run without the signal then starts over cleanly.
#[test]
fn a_stop_signal_ends_a_stage_after_one_batch_without_a_process_signal() {
    use radarmoseve::config::Config;
    use radarmoseve::run::Session;
    use radarmoseve::task::Task;
    use radarmoseve::train::{train_stage, StageOptions, StopSignal, Stopped};

    let dir = std::env::temp_dir().join(format!("radarmoseve-test-stop-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    use radarmoseve::data::synth::{generate, Difficulty, Preset, SynthParams};
    generate(&SynthParams::new(Preset::Road, Difficulty::Standard, 120, 5)).write(&dir.join("data")).unwrap();
    let cfg = Config::load(
        Some(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml"))),
        &[
            format!("data_path={}", dir.join("data").display()),
            format!("train.out_dir={}", dir.join("runs").display()),
            "epoch=1".into(),
        ],
    )
    .unwrap();
    let s = Session::open(cfg, false).unwrap();
    let stop = StopSignal::default();
    stop.stop();
    let err = train_stage(&s, Task::Eve, StageOptions::default(), &stop).unwrap_err();
    match err.downcast_ref::<Stopped>() {
        Some(Stopped::Interrupted { task: Task::Eve, epochs_done: 0, batches: 1 }) => {}
        other => panic!("expected a stop after 1 batch with 0 epochs saved, got {other:?} ({err:#})"),
    }
    assert!(!s.run().last(Task::Eve).exists(), "an unfinished epoch is never saved as `last`");
    let state = train_stage(&s, Task::Eve, StageOptions::default(), &StopSignal::default()).unwrap();
    assert!(state.finished && state.epochs_done == 1);
    let _ = std::fs::remove_dir_all(&dir);
}
