//! Weights that move freely between this project and PyTorch: reference key names,
//! safetensors in and out, `.pth` import, strict loading, PyTorch's default init and the
//! BatchNorm buffers.

mod common;

use radarmoseve::config::Config;
use radarmoseve::model::{BatchNorm, BnSettings, Mode, Model, Trace};
use radarmoseve::task::Task;
use radarmoseve::weights;
use std::path::Path;
use std::process::Command;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

fn small_config() -> Config {
    Config::load(None, &["num_point=128".into(), "model.transformer_dim=64".into()]).unwrap()
}

/// A model whose BatchNorm buffers are no longer the fresh ones (every fresh model has the
/// same), so that a round trip that loses them shows.
fn with_used_buffers(task: Task) -> Model {
    let model = Model::new(task, &small_config().net(), Device::Cpu);
    let x = Tensor::randn([2, 128, 4], (Kind::Float, Device::Cpu)) * 5.0;
    let _ = model.forward(&x, &x.flip([1]), true, &mut Trace::off());
    model
}

fn python(script: &str, args: &[&Path]) -> String {
    let out =
        Command::new(radarmoseve::python::Python::find().program).arg("-c").arg(script).args(args).output().unwrap();
    assert!(out.status.success(), "python failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// (key, dtype, shape) lines as the spec's state_dict files write them.
fn key_lines(vs: &VarStore) -> Vec<String> {
    let mut lines: Vec<String> = vs
        .variables()
        .iter()
        .map(|(k, t)| {
            let dtype = if t.kind() == Kind::Int64 { "int64" } else { "float32" };
            format!("{k} {dtype} {:?}", t.size()).replace(',', ", ").replace(",  ", ", ")
        })
        .collect();
    lines.sort();
    lines
}

#[test]
fn default_models_have_the_reference_parameter_counts() {
    let cfg = Config::default();
    assert_eq!(Model::new(Task::Eve, &cfg.net(), Device::Cpu).num_parameters(), 6_751_841);
    assert_eq!(Model::new(Task::Mos, &cfg.net(), Device::Cpu).num_parameters(), 12_342_146);
}

#[test]
fn state_dict_names_shapes_and_dtypes_match_the_spec() {
    let Some(spec) = common::shared_dir("spec") else {
        return;
    };
    for task in [Task::Eve, Task::Mos] {
        let text = std::fs::read_to_string(spec.join(format!("{task}_state_dict.txt"))).unwrap();
        let mut want: Vec<String> = text
            .lines()
            .filter(|l| !l.starts_with('#') && !l.is_empty())
            .map(|l| l.replace(", ", ",").replace(',', ", "))
            .collect();
        want.sort();
        let model = Model::new(task, &Config::default().net(), Device::Cpu);
        let got: Vec<String> = key_lines(&model.vs).iter().map(|l| l.replace(", ", ",").replace(',', ", ")).collect();
        assert_eq!(got, want, "{task}: state_dict differs from the spec");
    }
}

#[test]
fn saved_weights_load_in_python_with_reference_dtypes_and_back_here() {
    if !common::python_with("torch, safetensors") {
        return;
    }
    let dir = common::tmpdir("save");
    let model = with_used_buffers(Task::Mos);
    let path = dir.join("mos.safetensors");
    weights::save(&model.vs, &path).unwrap();
    let listing = python(
        "import sys\nfrom safetensors.torch import load_file\nsd = load_file(sys.argv[1])\n\
         for k in sorted(sd): print(k, str(sd[k].dtype).replace('torch.', ''), list(sd[k].shape))",
        &[&path],
    );
    let got: Vec<String> = listing.lines().map(str::to_string).collect();
    assert_eq!(got, key_lines(&model.vs));
    assert!(listing.contains("encoder.transition_downs.0.sa.mlp_bns.0.num_batches_tracked int64 []"));
    // And back: a fresh model (another init) loads the file exactly.
    tch::manual_seed(99);
    let other = Model::new(Task::Mos, &small_config().net(), Device::Cpu);
    weights::load(&other.vs, &path).unwrap();
    for (k, v) in model.vs.variables() {
        assert!(v.equal(&other.vs.variables()[&k]), "{k} differs after the round trip");
    }
}

const MAKE_PTH: &str = r#"
import sys, torch
from safetensors.torch import load_file
sd = load_file(sys.argv[1])
opt = {"state": {0: {"step": torch.tensor(3.0), "exp_avg": torch.zeros(2)}}, "param_groups": [{"lr": 1e-3, "params": [0]}]}
torch.save({"epoch": 7, "model_state_dict": sd, "optimizer_state_dict": opt}, sys.argv[2])
torch.save({"module." + k: v for k, v in sd.items()}, sys.argv[3])
"#;

#[test]
fn import_converts_reference_checkpoints() {
    if !common::python_with("torch, safetensors") {
        return;
    }
    let dir = common::tmpdir("import");
    let source = with_used_buffers(Task::Eve);
    let st = dir.join("source.safetensors");
    weights::save(&source.vs, &st).unwrap();
    let (full, bare) = (dir.join("ckpt.pth"), dir.join("bare.pth"));
    python(MAKE_PTH, &[&st, &full, &bare]);

    for (pth, epoch) in [(&full, Some(7)), (&bare, None)] {
        let to = dir.join(format!("{}.safetensors", pth.file_stem().unwrap().to_string_lossy()));
        let target = Model::new(Task::Eve, &small_config().net(), Device::Cpu);
        let imported = weights::import_pth(pth, &to, &target.vs).unwrap();
        assert_eq!(imported.epoch, epoch);
        for (k, v) in source.vs.variables() {
            assert!(v.equal(&target.vs.variables()[&k]), "{k} differs after import");
        }
        // The file on disk is the checkpoint too, and it is never overwritten.
        let again = Model::new(Task::Eve, &small_config().net(), Device::Cpu);
        weights::load(&again.vs, &to).unwrap();
        assert!(weights::import_pth(pth, &to, &again.vs).unwrap_err().to_string().contains("not overwriting"));
    }

    // The command line does the same and refuses a model that does not fit.
    let out = Command::new(common::bin())
        .args(["import", "--task", "eve", "--from"])
        .arg(&full)
        .arg("--to")
        .arg(dir.join("wrong.safetensors"))
        .arg("model.transformer_dim=32")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("does not fit")
            && stderr
                .contains("backbone.cross_attention.fc1.0.weight: model has Float [32, 128], file has Float [64, 128]"),
        "{stderr}"
    );
    assert!(!dir.join("wrong.safetensors").exists(), "a rejected import leaves no file");

    // A small file that would deflate to 100 MB, far above what this model's checkpoint
    // holds, is refused from its zip directory before torch reads it.
    let bomb = dir.join("bomb.pth");
    python(
        "import sys, zipfile\nwith zipfile.ZipFile(sys.argv[1], 'w', zipfile.ZIP_DEFLATED) as z:\n    z.writestr('archive/data/0', bytes(100_000_000))",
        &[&bomb],
    );
    assert!(std::fs::metadata(&bomb).unwrap().len() < 1_000_000);
    let target = Model::new(Task::Eve, &small_config().net(), Device::Cpu);
    let e = format!("{:#}", weights::import_pth(&bomb, &dir.join("bomb.safetensors"), &target.vs).unwrap_err());
    assert!(e.contains("unpacks to 100000000 bytes, above the"), "{e}");
    assert!(!dir.join("bomb.safetensors").exists());
}

#[test]
fn loading_is_all_or_nothing_and_lists_the_mismatches() {
    let dir = common::tmpdir("mismatch");
    let eve = Model::new(Task::Eve, &small_config().net(), Device::Cpu);
    let path = dir.join("eve.safetensors");
    weights::save(&eve.vs, &path).unwrap();
    let mos = Model::new(Task::Mos, &small_config().net(), Device::Cpu);
    let before = mos.vs.variables()["encoder.fc1.0.weight"].copy();
    let e = format!("{:#}", weights::load(&mos.vs, &path).unwrap_err());
    assert!(e.contains("missing key encoder.") && e.contains("unexpected key backbone."), "{e}");
    assert!(e.contains("and ") && e.contains("more"), "long lists are cut: {e}");
    let total = mos.vs.variables().len() + eve.vs.variables().len();
    assert!(e.contains(&format!("({total} problems;")), "the header counts every problem, not the lines: {e}");
    assert!(before.equal(&mos.vs.variables()["encoder.fc1.0.weight"]), "nothing was loaded");
    let wider = Model::new(
        Task::Eve,
        &Config::load(None, &["num_point=128".into(), "model.transformer_dim=32".into()]).unwrap().net(),
        Device::Cpu,
    );
    let e = format!("{:#}", weights::load(&wider.vs, &path).unwrap_err());
    assert!(
        e.contains("backbone.cross_attention.fc1.0.weight: model has Float [32, 128], file has Float [64, 128]"),
        "{e}"
    );
    // A NaN weight is refused by name, and nothing is loaded.
    let poisoned = Model::new(Task::Eve, &small_config().net(), Device::Cpu);
    tch::no_grad(|| {
        let _ = poisoned.vs.variables()["backbone.fc1.0.weight"].get(0).get(0).fill_(f64::NAN);
    });
    let nan_path = dir.join("nan.safetensors");
    weights::save(&poisoned.vs, &nan_path).unwrap();
    let before = eve.vs.variables()["backbone.fc1.0.weight"].copy();
    let e = format!("{:#}", weights::load(&eve.vs, &nan_path).unwrap_err());
    assert!(e.contains("1 tensors hold NaN or infinite values, such as backbone.fc1.0.weight"), "{e}");
    assert!(before.equal(&eve.vs.variables()["backbone.fc1.0.weight"]), "nothing was loaded");
}

#[test]
fn default_init_follows_pytorch() {
    tch::manual_seed(1);
    let model = Model::new(Task::Eve, &Config::default().net(), Device::Cpu);
    let vars = model.vs.variables();
    // nn.Linear(512, 512): U(-1/sqrt(512), 1/sqrt(512)) for weight and bias.
    for (key, fan_in) in [
        ("backbone.transformer1.fc_gamma.0.weight", 512.0),
        ("backbone.transition_downs.0.sa.mlp_convs.0.weight", 35.0),
        ("fc_speed2.0.bias", 128.0),
    ] {
        let w = &vars[key];
        let bound = 1.0 / f64::sqrt(fan_in);
        let max = w.abs().max().double_value(&[]);
        let std = w.std(true).double_value(&[]);
        assert!(max <= bound && max > 0.9 * bound, "{key}: max |w| {max}, bound {bound}");
        let want = bound / 3f64.sqrt();
        assert!((std - want).abs() < 0.1 * want, "{key}: std {std}, uniform gives {want}");
    }
    let bn = "backbone.transition_downs.0.sa.mlp_bns.0";
    assert!(vars[&format!("{bn}.weight")].equal(&Tensor::ones([64], (Kind::Float, Device::Cpu))));
    assert!(vars[&format!("{bn}.bias")].equal(&Tensor::zeros([64], (Kind::Float, Device::Cpu))));
    assert!(vars[&format!("{bn}.running_var")].equal(&Tensor::ones([64], (Kind::Float, Device::Cpu))));
    assert_eq!(vars[&format!("{bn}.num_batches_tracked")].int64_value(&[]), 0);
}

#[test]
fn batchnorm_momentum_is_changeable_and_counts_batches() {
    let vs = VarStore::new(Device::Cpu);
    let momentum = BnSettings::new(0.1);
    let bn = BatchNorm::new(&vs.root(), 3, &momentum);
    tch::manual_seed(3);
    let x = Tensor::randn([40, 3], (Kind::Float, Device::Cpu)) * 2.0 + 1.0;
    let train = Mode { train: true, dropout: 0.0, fused: true, maps: false };
    let vars = vs.variables();
    let (mean, var) = (x.mean_dim(0, false, Kind::Float), x.var_dim(0, true, false));
    let _ = bn.forward(&x, train);
    assert!(vars["running_mean"].allclose(&(&mean * 0.1), 1e-5, 1e-6, false));
    momentum.set(0.5);
    let _ = bn.forward(&x, train);
    let want_mean = &mean * 0.1 * 0.5 + &mean * 0.5;
    let want_var = ((var.ones_like() * 0.9 + &var * 0.1) * 0.5) + &var * 0.5;
    assert!(vars["running_mean"].allclose(&want_mean, 1e-5, 1e-6, false));
    assert!(vars["running_var"].allclose(&want_var, 1e-5, 1e-6, false));
    assert_eq!(vars["num_batches_tracked"].int64_value(&[]), 2);
    // Eval uses the running statistics and counts nothing.
    let y = bn.forward(&x, Mode::eval());
    let want = (&x - &want_mean) / (&want_var + 1e-5).sqrt();
    assert!(y.allclose(&want, 1e-4, 1e-5, false));
    assert_eq!(vars["num_batches_tracked"].int64_value(&[]), 2);
}

#[test]
fn a_train_forward_counts_one_batch_per_frame_in_every_batchnorm() {
    // The encoder's BatchNorms see both frames, the MOS decoder's (transition ups) the
    // current frame only; the reference's golden buffers count the same.
    for (task, bns) in [(Task::Eve, 4), (Task::Mos, 8)] {
        let model = with_used_buffers(task);
        let counts: Vec<(String, i64)> = model
            .vs
            .variables()
            .into_iter()
            .filter(|(k, _)| k.ends_with(".num_batches_tracked"))
            .map(|(k, v)| (k, v.int64_value(&[])))
            .collect();
        assert_eq!(counts.len(), bns, "{task}: BatchNorms");
        for (k, n) in counts {
            let frames = if k.starts_with("transition_ups.") { 1 } else { 2 };
            assert_eq!(n, frames, "{task}: {k}: one update per frame it sees");
        }
    }
}
