//! TorchScript export checked against two real clients: Python's `torch.jit.load` and tch's
//! `CModule`, on inputs the export never saw.

mod common;

use radarmoseve::config::Config;
use radarmoseve::export::{export, Deployable};
use radarmoseve::model::{Model, Task};
use radarmoseve::train::run::RunDir;
use radarmoseve::weights;
use std::path::Path;
use tch::{CModule, Device, IValue, Kind, Tensor};

/// A run folder with untrained (randomly initialised) best models of the tiny config.
fn make_run(dir: &Path) -> Config {
    let cfg = Config::load(
        Some(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/configs/tiny.yaml"
        ))),
        &[],
    )
    .unwrap();
    let run = RunDir {
        root: dir.to_path_buf(),
    };
    run.bind_config(&cfg, false).unwrap();
    for (task, seed) in [(Task::Eve, 1), (Task::Mos, 2)] {
        tch::manual_seed(seed);
        let m = Model::new(task, &cfg, Device::Cpu);
        weights::save(&m.vs, &run.best(task)).unwrap();
    }
    cfg
}

fn frame(n: i64, seed: i64) -> Tensor {
    tch::manual_seed(seed);
    let u = Tensor::rand([1, n, 4], (Kind::Float, Device::Cpu));
    u * Tensor::from_slice(&[30f32, 40.0, 3.0, 12.0])
        + Tensor::from_slice(&[-15f32, 2.0, -1.0, -9.0])
}

fn rel(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).norm().double_value(&[]) / b.norm().double_value(&[]).max(1e-12)
}

#[test]
fn exported_models_agree_with_rust_in_python_and_tch() {
    let dir = common::tmpdir("export");
    let cfg = make_run(&dir.join("run"));
    let paths = export(&dir.join("run"), Some(&dir.join("out")), false).unwrap();
    assert!(
        export(&dir.join("run"), Some(&dir.join("out")), false).is_err(),
        "never overwrites without --force"
    );

    // Inputs the export never saw (it traced with seeds 100–102).
    let p: Vec<Tensor> = (0..3).map(|i| frame(cfg.num_point, 7 + i)).collect();
    let d = Deployable::from_run(
        &cfg,
        &RunDir {
            root: dir.join("run"),
        },
    )
    .unwrap();
    let (speed, logits) = tch::no_grad(|| d.forward(&p[0], &p[1], &p[2]));
    let xy: Vec<Tensor> = p
        .iter()
        .map(radarmoseve::compensation::to_xy_plane)
        .collect();
    let eve = tch::no_grad(|| d.eve(&xy[0], &xy[1]));
    assert_eq!(logits.size(), vec![1, cfg.num_point, 2]);

    // tch's CModule.
    let moseve = CModule::load(&paths[2]).unwrap();
    let out = moseve
        .forward_is(
            &p.iter()
                .map(|t| IValue::Tensor(t.shallow_clone()))
                .collect::<Vec<_>>(),
        )
        .unwrap();
    let IValue::Tuple(items) = out else {
        panic!("moseve.pt returns a pair, got {out:?}")
    };
    let (IValue::Tensor(s), IValue::Tensor(l)) = (&items[0], &items[1]) else {
        panic!("tensors expected")
    };
    assert!(
        rel(s, &speed) < 1e-5 && rel(l, &logits) < 1e-5,
        "tch: speed {} logits {}",
        rel(s, &speed),
        rel(l, &logits)
    );
    let e = CModule::load(&paths[0])
        .unwrap()
        .forward_ts(&[&xy[0], &xy[1]])
        .unwrap();
    assert!(rel(&e, &eve) < 1e-5);

    // Python's torch.jit.load, from the .venv.
    let inputs = dir.join("inputs.safetensors");
    Tensor::write_safetensors(&[("p0", &p[0]), ("p1", &p[1]), ("p2", &p[2])], &inputs).unwrap();
    let outputs = dir.join("outputs.safetensors");
    let script = r#"
import sys, torch
from safetensors.torch import load_file, save_file
x = load_file(sys.argv[1])
m = torch.jit.load(sys.argv[2] + "/moseve.pt")
s, l = m(x["p0"], x["p1"], x["p2"])
save_file({"speed": s.contiguous(), "logits": l.contiguous()}, sys.argv[3])
"#;
    let status = std::process::Command::new(weights::python())
        .arg("-c")
        .arg(script)
        .arg(&inputs)
        .arg(dir.join("out"))
        .arg(&outputs)
        .status();
    match status {
        Ok(st) if st.success() => {
            let got = common::read(&outputs);
            assert!(rel(&got["speed"], &speed) < 1e-5 && rel(&got["logits"], &logits) < 1e-5);
        }
        other => panic!("python torch.jit.load failed: {other:?}"),
    }
}
