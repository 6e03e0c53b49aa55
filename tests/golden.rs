//! Parity with the tensors produced by the reference PyTorch code (`tests/fixtures/golden`).
//! Its README allows 1e-4 relative for outputs and intermediates and 1e-3 for gradients;
//! the bounds here are about ten times the errors measured, so that a regression far
//! below the README's bounds is still caught.

mod common;

use common::{backends, golden_dir, read, rel_err};
use radarmoseve::config::Config;
use radarmoseve::loss::{eve_loss, mos_loss};
use radarmoseve::model::{Model, Trace};
use radarmoseve::neighbours::{FpsStart, NeighbourBackend};
use radarmoseve::task::Task;
use radarmoseve::weights;
use tch::Device;

/// About ten times the largest relative errors measured (torch 2.11.0 on this project's
/// 2-core Xeon, every backend): eval outputs 2.4e-7, intermediates 2.0e-7, train outputs,
/// losses and buffers 3.1e-7; gradients 5.8e-5 (they grow through the backward, most for
/// the smallest gradients). The reference README's bounds are 1e-4 and 1e-3.
const OUTPUT: f64 = 3e-6;
const GRADIENT: f64 = 6e-4;

fn golden_config(backend: NeighbourBackend, dropout: f64) -> Config {
    let mut cfg = Config { num_point: 128, ..Config::default() };
    cfg.model.transformer_dim = 64;
    cfg.model.fps_start = FpsStart::First;
    cfg.model.neighbours = backend;
    cfg.model.dropout = dropout;
    cfg.validate().unwrap();
    cfg
}

fn golden_model(dir: &std::path::Path, task: Task, backend: NeighbourBackend, dropout: f64) -> Model {
    let model = Model::new(task, &golden_config(backend, dropout).net(), Device::Cpu);
    weights::load(&model.vs, &dir.join(format!("small.{task}.weights.safetensors"))).unwrap();
    model
}

/// The finest levels' attention maps, which the fixtures leave out (their README says why).
fn left_out(key: &str) -> bool {
    ["inter.transformer1.1#", "inter.transformers.0.1#", "inter.decoder.transformers."]
        .iter()
        .any(|p| key.starts_with(p))
        && key.contains(".1#")
}

fn check_eval(task: Task) {
    let dir = golden_dir();
    let g = read(&dir.join(format!("small.{task}.eval.safetensors")));
    for backend in backends() {
        let model = golden_model(&dir, task, backend, 0.2);
        let mut trace = Trace::on();
        let out = tch::no_grad(|| model.forward(&g["x1"], &g["x2"], false, &mut trace));
        let e = rel_err(&out, &g["output"]);
        println!("{task} {backend:?} eval output rel err {e:.3e}");
        assert!(e <= OUTPUT, "{task} {backend:?}: output rel err {e}");
        let expected: Vec<&String> = g.keys().filter(|k| k.starts_with("inter.")).collect();
        assert!(!expected.is_empty());
        let mut worst = 0f64;
        for key in &expected {
            let (_, got) = trace
                .tensors
                .iter()
                .find(|(k, _)| k == *key)
                .unwrap_or_else(|| panic!("{task}: the forward recorded no {key}"));
            let e = rel_err(got, &g[*key]);
            assert!(e <= OUTPUT, "{task} {backend:?}: {key} rel err {e}");
            worst = worst.max(e);
        }
        let unmatched: Vec<&String> =
            trace.tensors.iter().map(|(k, _)| k).filter(|k| !g.contains_key(*k) && !left_out(k)).collect();
        assert!(unmatched.is_empty(), "{task}: recorded intermediates the golden file lacks: {unmatched:?}");
        println!("{task} {backend:?}: {} intermediates, worst rel err {worst:.3e}", expected.len());
    }
}

#[test]
fn eve_eval_matches_reference() {
    check_eval(Task::Eve);
}

#[test]
fn mos_eval_matches_reference() {
    check_eval(Task::Mos);
}

/// Train mode with dropout 0: output, loss, every gradient and the BN buffers after one
/// forward (two BN updates per layer, one per frame).
fn check_train(task: Task) {
    let dir = golden_dir();
    let g = read(&dir.join(format!("small.{task}.train.safetensors")));
    for backend in [NeighbourBackend::Torch, NeighbourBackend::Rust] {
        let model = golden_model(&dir, task, backend, 0.0);
        let out = model.forward(&g["x1"], &g["x2"], true, &mut Trace::off());
        let e = rel_err(&out, &g["output"]);
        assert!(e <= OUTPUT, "{task} {backend:?}: train output rel err {e}");
        let mut worst_other = e;
        let loss = match task {
            Task::Eve => {
                let l = eve_loss(&out, &g["v_gt"], &g["x1"], &g["seg"], 1.0);
                for (ours, key) in [(&l.mse, "loss_mse"), (&l.doppler, "loss_doppler")] {
                    let e = rel_err(&ours.view([1]), &g[key]);
                    assert!(e <= OUTPUT, "{task} {backend:?}: {key} rel err {e}");
                    worst_other = worst_other.max(e);
                }
                l.total
            }
            Task::Mos => mos_loss(&out, &g["seg"], None),
        };
        let e = rel_err(&loss.view([1]), &g["loss"]);
        assert!(e <= OUTPUT, "{task}: loss rel err {e}");
        worst_other = worst_other.max(e);
        loss.backward();
        let vars = model.vs.variables();
        // Some gradients are zero analytically: a conv or linear bias in front of a
        // train-mode BatchNorm, or a bias in front of the softmax over the neighbour axis
        // (shift invariant). Both sides then hold float32 rounding noise, so such a
        // gradient must be near zero here too rather than match the other side's noise.
        let largest = g
            .iter()
            .filter(|(k, _)| k.starts_with("grad."))
            .map(|(_, t)| t.norm().double_value(&[]))
            .fold(0.0, f64::max);
        let zero = 1e-5 * largest;
        let (mut grads, mut buffers, mut worst_grad, mut zeros) = (0, 0, 0f64, 0);
        for (key, var) in &vars {
            if let Some(expected) = g.get(&format!("grad.{key}")) {
                let ours = var.grad();
                let e = if expected.norm().double_value(&[]) < zero {
                    let n = ours.norm().double_value(&[]);
                    assert!(n < zero, "{task} {backend:?}: grad.{key} is zero in the reference, ours has norm {n}");
                    zeros += 1;
                    0.0
                } else {
                    rel_err(&ours, expected)
                };
                if e > GRADIENT / 10.0 {
                    println!(
                        "  {task} {backend:?}: grad.{key} rel err {e:.3e} (norm {:.3e})",
                        expected.norm().double_value(&[])
                    );
                }
                assert!(e <= GRADIENT, "{task} {backend:?}: grad.{key} rel err {e}");
                worst_grad = worst_grad.max(e);
                grads += 1;
            }
            if let Some(expected) = g.get(&format!("buffer_after.{key}")) {
                if expected.kind() == tch::Kind::Int64 {
                    assert_eq!(var.int64_value(&[]), expected.int64_value(&[]), "{key}");
                } else {
                    let e = rel_err(var, expected);
                    assert!(e <= OUTPUT, "{task}: buffer_after.{key} rel err {e}");
                    worst_other = worst_other.max(e);
                }
                buffers += 1;
            }
        }
        assert_eq!(grads, model.vs.trainable_variables().len(), "{task}: every parameter has a golden gradient");
        assert_eq!(grads + buffers, vars.len(), "{task}: every buffer is checked");
        println!("{task} {backend:?}: output, losses and buffers worst rel err {worst_other:.3e}, {grads} grads (worst {worst_grad:.3e}; {zeros} analytically zero), {buffers} buffers");
    }
}

#[test]
fn eve_train_step_matches_reference() {
    check_train(Task::Eve);
}

#[test]
fn mos_train_step_matches_reference() {
    check_train(Task::Mos);
}

#[test]
fn forward_command_reproduces_golden_outputs() {
    let dir = golden_dir();
    let tmp = common::tmpdir("forward");
    for task in [Task::Eve, Task::Mos] {
        let out = tmp.join(format!("{task}.safetensors"));
        let status = std::process::Command::new(common::bin())
            .args(["forward", "--task", &task.to_string()])
            .arg("--weights")
            .arg(dir.join(format!("small.{task}.weights.safetensors")))
            .arg("--inputs")
            .arg(dir.join(format!("small.{task}.eval.safetensors")))
            .arg("--output")
            .arg(&out)
            .args(["num_point=128", "model.transformer_dim=64"])
            .status()
            .unwrap();
        assert!(status.success());
        let got = read(&out);
        let want = read(&dir.join(format!("small.{task}.eval.safetensors")));
        let e = rel_err(&got["output"], &want["output"]);
        assert!(e <= OUTPUT, "{task}: forward command rel err {e}");
    }
}

#[test]
fn fps_picks_match_golden_centres() {
    // The transition-down outputs are the FPS-picked positions: identical picks give
    // identical positions, bit for bit.
    let dir = golden_dir();
    let g = read(&dir.join("small.eve.eval.safetensors"));
    for backend in backends() {
        let model = golden_model(&dir, Task::Eve, backend, 0.2);
        let mut trace = Trace::on();
        let _ = tch::no_grad(|| model.forward(&g["x1"], &g["x2"], false, &mut trace));
        let mut matched = 0;
        for (k, t) in &trace.tensors {
            if k.starts_with("inter.transition_downs.") && k.contains(".0#") {
                assert!(t.equal(&g[k]), "{backend:?}: {k} differs: FPS picked other points");
                matched += 1;
            }
        }
        // Two transition downs, each run on both frames.
        assert_eq!(matched, 4, "{backend:?}: the FPS centres of every transition down were compared");
    }
}
