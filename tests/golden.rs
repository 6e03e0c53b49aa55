//! Parity with the tensors produced by the reference PyTorch code (`../shared/golden`).
//! Tolerances from its README: outputs and intermediates 1e-4 relative, gradients 1e-3.

mod common;

use common::{read, rel_err, shared_dir};
use radarmoseve::config::Config;
use radarmoseve::loss::{eve_loss, mos_loss};
use radarmoseve::model::{Model, Trace};
use radarmoseve::neighbours::{FpsStart, NeighbourBackend};
use radarmoseve::task::Task;
use radarmoseve::weights;
use tch::Device;

const BACKENDS: [NeighbourBackend; 3] = [NeighbourBackend::Torch, NeighbourBackend::Rust, NeighbourBackend::Native];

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

fn check_eval(task: Task) {
    let Some(dir) = shared_dir("golden") else {
        return;
    };
    let g = read(&dir.join(format!("small.{task}.eval.safetensors")));
    for backend in BACKENDS {
        let model = golden_model(&dir, task, backend, 0.2);
        let mut trace = Trace::on();
        let out = tch::no_grad(|| model.forward(&g["x1"], &g["x2"], false, &mut trace));
        let e = rel_err(&out, &g["output"]);
        println!("{task} {backend:?} eval output rel err {e:.3e}");
        assert!(e <= 1e-4, "{task} {backend:?}: output rel err {e}");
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
            assert!(e <= 1e-4, "{task} {backend:?}: {key} rel err {e}");
            worst = worst.max(e);
        }
        assert_eq!(trace.tensors.len(), expected.len(), "{task}: recorded intermediates the golden file lacks");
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
    let Some(dir) = shared_dir("golden") else {
        return;
    };
    let g = read(&dir.join(format!("small.{task}.train.safetensors")));
    for backend in [NeighbourBackend::Torch, NeighbourBackend::Rust] {
        let model = golden_model(&dir, task, backend, 0.0);
        let out = model.forward(&g["x1"], &g["x2"], true, &mut Trace::off());
        let e = rel_err(&out, &g["output"]);
        assert!(e <= 1e-4, "{task} {backend:?}: train output rel err {e}");
        let loss = match task {
            Task::Eve => {
                let l = eve_loss(&out, &g["v_gt"], &g["x1"], &g["seg"], 1.0);
                assert!(rel_err(&l.mse.view([1]), &g["loss_mse"]) <= 1e-4);
                assert!(rel_err(&l.doppler.view([1]), &g["loss_doppler"]) <= 1e-4);
                l.total
            }
            Task::Mos => mos_loss(&out, &g["seg"], None),
        };
        let e = rel_err(&loss.view([1]), &g["loss"]);
        assert!(e <= 1e-4, "{task}: loss rel err {e}");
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
                if e > 1e-4 {
                    println!(
                        "  {task} {backend:?}: grad.{key} rel err {e:.3e} (norm {:.3e})",
                        expected.norm().double_value(&[])
                    );
                }
                assert!(e <= 1e-3, "{task} {backend:?}: grad.{key} rel err {e}");
                worst_grad = worst_grad.max(e);
                grads += 1;
            }
            if let Some(expected) = g.get(&format!("buffer_after.{key}")) {
                if expected.kind() == tch::Kind::Int64 {
                    assert_eq!(var.int64_value(&[]), expected.int64_value(&[]), "{key}");
                } else {
                    let e = rel_err(var, expected);
                    assert!(e <= 1e-4, "{task}: buffer_after.{key} rel err {e}");
                }
                buffers += 1;
            }
        }
        assert_eq!(grads, model.vs.trainable_variables().len(), "{task}: every parameter has a golden gradient");
        assert_eq!(grads + buffers, vars.len(), "{task}: every buffer is checked");
        println!("{task} {backend:?}: loss rel err {e:.3e}, {grads} grads (worst {worst_grad:.3e}; {zeros} analytically zero), {buffers} buffers");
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
    let Some(dir) = shared_dir("golden") else {
        return;
    };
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
        assert!(e <= 1e-4, "{task}: forward command rel err {e}");
    }
}

#[test]
fn fps_picks_match_golden_centres() {
    // The transition-down outputs are the FPS-picked positions: identical picks give
    // identical positions, bit for bit.
    let Some(dir) = shared_dir("golden") else {
        return;
    };
    let g = read(&dir.join("small.eve.eval.safetensors"));
    for backend in BACKENDS {
        let model = golden_model(&dir, Task::Eve, backend, 0.2);
        let mut trace = Trace::on();
        let _ = tch::no_grad(|| model.forward(&g["x1"], &g["x2"], false, &mut trace));
        for (k, t) in &trace.tensors {
            if k.starts_with("inter.transition_downs.") && k.contains(".0#") {
                assert!(t.equal(&g[k]), "{backend:?}: {k} differs: FPS picked other points");
            }
        }
    }
}
