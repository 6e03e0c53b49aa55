//! The paper's ablation switches (Tables 3 and 4, the supplementary Doppler loss): each
//! builds a network whose parameters are a subset of the full model's, with the same names,
//! and trains and evaluates through the ordinary pipeline.

mod common;

use radarmoseve::config::Config;
use radarmoseve::model::Model;
use radarmoseve::task::Task;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

fn tiny(overrides: &[&str]) -> Config {
    let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml"));
    Config::load(Some(path), &overrides.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap()
}

fn shapes(cfg: &Config, task: Task) -> BTreeMap<String, Vec<i64>> {
    let m = Model::new(task, &cfg.net(), tch::Device::Cpu);
    m.vs.variables().into_iter().map(|(k, v)| (k, v.size())).collect()
}

#[test]
fn every_switch_keeps_the_reference_names_and_drops_only_what_it_switches_off() {
    for task in [Task::Eve, Task::Mos] {
        let full = shapes(&tiny(&[]), task);
        for switch in [
            "model.object_attention=knn",
            "model.scenario_attention=knn",
            "model.cross_attention=false",
            "model.eve_velocity=false",
            "model.mos_velocity=none",
            "model.mos_velocity=raw",
            "model.mos_velocity=compensated_only",
        ] {
            let variant = shapes(&tiny(&[switch]), task);
            // The first layer's input channels: 3 without the velocity, 1 for MOS's sanity
            // model (v' alone), else the paper's 4.
            let channels = match (task, switch) {
                (Task::Eve, "model.eve_velocity=false") | (Task::Mos, "model.mos_velocity=none") => 3,
                (Task::Mos, "model.mos_velocity=compensated_only") => 1,
                _ => 4,
            };
            for (name, shape) in &variant {
                let want =
                    full.get(name).unwrap_or_else(|| panic!("{task} {switch}: `{name}` is not a reference name"));
                let input_layer = name.ends_with("fc1.0.weight") && !name.contains("transformer");
                if shape != want {
                    assert!(
                        input_layer && shape[1] == channels && want[1] == 4,
                        "{task} {switch}: {name} {shape:?} vs {want:?}"
                    );
                }
            }
            let dropped: Vec<&String> = full.keys().filter(|k| !variant.contains_key(*k)).collect();
            if switch == "model.cross_attention=false" {
                assert!(!dropped.is_empty() && dropped.iter().all(|k| k.contains("cross_attention")), "{dropped:?}");
            } else {
                assert!(dropped.is_empty(), "{task} {switch} dropped {dropped:?}");
            }
            let prefix = if task == Task::Eve { "backbone" } else { "encoder" };
            assert_eq!(variant[&format!("{prefix}.fc1.0.weight")][1], channels, "{task} {switch}");
        }
    }
}

#[test]
fn the_switches_change_what_the_network_computes() {
    let x1 = radarmoseve::data::synth::uniform_frames(1, 64);
    let x2 = radarmoseve::data::synth::uniform_frames(1, 64);
    let out = |switch: &[&str]| {
        let cfg = tiny(&[&["model.fps_start=first", "model.dropout=0"], switch].concat());
        tch::manual_seed(11);
        let m = Model::new(Task::Eve, &cfg.net(), tch::Device::Cpu);
        tch::no_grad(|| m.forward(&x1, &x2, false, &mut radarmoseve::model::Trace::off()))
    };
    let full = out(&[]);
    assert!(full.equal(&out(&[])), "the same switches give the same output");
    for switch in ["model.object_attention=knn", "model.scenario_attention=knn"] {
        assert!(!full.equal(&out(&[switch])), "{switch} changed nothing");
    }
    // Without cross-attention the previous frame is not used at all.
    let cfg = tiny(&["model.fps_start=first", "model.dropout=0", "model.cross_attention=false"]);
    tch::manual_seed(11);
    let m = Model::new(Task::Eve, &cfg.net(), tch::Device::Cpu);
    let other = radarmoseve::data::synth::uniform_frames(1, 64);
    let (a, b) = tch::no_grad(|| {
        let t = &mut radarmoseve::model::Trace::off();
        (m.forward(&x1, &x2, false, t), m.forward(&x1, &other, false, t))
    });
    assert!(a.equal(&b));
}

/// `precision: bf16` runs the products (and the attention's softmax) in bf16 with float32
/// normalisation: the outputs follow float32's to bf16's few significant digits, and do
/// differ from them, so the bf16 path is the one taken. The reference's golden weights
/// and inputs make the comparison the same on every run: the error of a freshly seeded
/// model ranges from 6e-4 to 0.2 over seeds (EVE's one output can be near zero), and
/// torch's generator is shared with the tests running beside this one.
#[test]
fn bf16_follows_float32_within_bf16_rounding() {
    let dir = common::golden_dir();
    for task in [Task::Eve, Task::Mos] {
        let g = common::read(&dir.join(format!("small.{task}.eval.safetensors")));
        let out = |precision: &str| {
            let o =
                ["num_point=128", "model.transformer_dim=64", "model.fps_start=first", "model.dropout=0", precision];
            let cfg = Config::load(None, &o.map(String::from)).unwrap();
            let m = Model::new(task, &cfg.net(), tch::Device::Cpu);
            radarmoseve::weights::load(&m.vs, &dir.join(format!("small.{task}.weights.safetensors"))).unwrap();
            tch::no_grad(|| m.forward(&g["x1"], &g["x2"], false, &mut radarmoseve::model::Trace::off()))
        };
        let (f32_out, bf16_out) = (out("precision=f32"), out("precision=bf16"));
        assert_eq!(bf16_out.kind(), tch::Kind::Float, "{task}: outputs reach losses in float32");
        let rel = common::rel_err(&bf16_out, &f32_out);
        println!("{task}: bf16 output relative error {rel:.3e} from float32");
        // Measured 1.416e-3 (EVE) and 8.839e-3 (MOS), the same on every run, since a pass
        // without gradients folds BatchNorm into its product and rounds the product before
        // the bias (5.566e-3 and 5.080e-3 before): held within 3x either way (the float32
        // path gives 0 exactly, so the lower bound shows the bf16 path is taken).
        assert!(rel > 4.7e-4 && rel < 2.7e-2, "{task}: bf16 is {rel:e} (relative) from float32");
    }
}

/// The Point Transformer baseline (kNN attention everywhere, no cross-attention, no
/// velocity) and the raw-velocity MOS without the Doppler loss both train and evaluate.
#[test]
fn ablated_pipelines_train_and_evaluate() {
    let dir = common::tmpdir("ablations");
    let data = common::synth(&dir, 300, 6);
    let variants: [(&str, &[&str]); 2] = [
        (
            "pt",
            &[
                "model.object_attention=knn",
                "model.scenario_attention=knn",
                "model.cross_attention=false",
                "model.eve_velocity=false",
                "model.mos_velocity=none",
            ],
        ),
        ("raw", &["model.mos_velocity=raw", "train.doppler_loss_weight=0"]),
    ];
    for (name, switches) in variants {
        let o = Command::new(common::bin())
            .arg("pipeline")
            .args(["--config", concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml")])
            .arg(format!("data_path={}", data.display()))
            .arg(format!("train.out_dir={}", dir.join("runs").display()))
            .args([&format!("experiment={name}"), "eve.epoch=1", "mos.epoch=1"])
            .args(switches)
            .output()
            .unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        assert!(o.status.success(), "{name}:\n{text}");
        let run = dir.join("runs").join(name);
        let results: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("results.json")).unwrap()).unwrap();
        assert!(results["eve"][0]["mae"].as_f64().is_some_and(f64::is_finite), "{name}: {results}");
        assert!(results["mos"][0]["overall_accuracy"].as_f64().is_some_and(|a| (0.0..=1.0).contains(&a)), "{name}");
        // The switches reached the run: its config records them, and the weights have
        // cross-attention exactly where it is on.
        let cfg: serde_yaml::Value =
            serde_yaml::from_str(&std::fs::read_to_string(run.join("config.yaml")).unwrap()).unwrap();
        for switch in switches {
            let (key, want) = switch.split_once('=').unwrap();
            let got = key.split('.').fold(&cfg, |v, part| &v[part]);
            let want: serde_yaml::Value = serde_yaml::from_str(want).unwrap();
            let same = match (got.as_f64(), want.as_f64()) {
                (Some(a), Some(b)) => a == b,
                _ => *got == want,
            };
            assert!(same, "{name}: config.yaml has {key} = {got:?}, the run was given {want:?}");
        }
        let cross = !switches.contains(&"model.cross_attention=false");
        for stage in ["eve", "mos"] {
            let keys = common::read(&run.join(stage).join("best.safetensors"));
            assert_eq!(
                keys.keys().any(|k| k.contains("cross_attention")),
                cross,
                "{name} {stage}: cross-attention weights"
            );
        }
    }
}
