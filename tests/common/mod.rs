//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::PathBuf;
use tch::Tensor;

/// The file `make test` counts skipped tests from (one `binary::test<TAB>reason` line each).
pub const SKIP_LEDGER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/target/skipped-tests.tsv");

/// Records that the running test skips `what` because a prerequisite is missing: said on
/// stderr and written to [`SKIP_LEDGER`], so that `make test` lists and counts it (cargo
/// would show the test as `ok`). Under `CI=true`, where every prerequisite is installed, a
/// missing one fails the test instead.
pub fn skip(what: &str) {
    let test = std::thread::current().name().unwrap_or("unnamed").to_string();
    let binary = std::env::current_exe()
        .ok()
        .and_then(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .map(|s| s.rsplit_once('-').map_or(s.clone(), |(name, _hash)| name.to_string()))
        .unwrap_or_default();
    assert!(std::env::var("CI").as_deref() != Ok("true"), "{binary}::{test}: {what}; under CI=true nothing may skip");
    eprintln!("SKIPPED {binary}::{test}: {what}");
    use std::io::Write as _;
    if let Ok(mut f) = std::fs::OpenOptions::new().create(true).append(true).open(SKIP_LEDGER) {
        let _ = writeln!(f, "{binary}::{test}\t{}", what.replace(['\t', '\n'], " "));
    }
}

/// `../shared/<sub>` beside the repository, where the real recordings and the reference
/// state_dict listings live. A user's clone does not have it: the test skips, counted.
pub fn shared_dir(sub: &str) -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared").join(sub);
    if dir.exists() {
        Some(dir)
    } else {
        skip(&format!("{} is absent (it ships beside the repository, not in it)", dir.display()));
        None
    }
}

/// The golden tensors of the reference code, carried in the repository.
pub fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/golden")
}

/// True where the `.venv`'s Python imports `modules` (comma-separated); otherwise the
/// test skips, counted.
pub fn python_with(modules: &str) -> bool {
    let python = radarmoseve::weights::python();
    let ok = std::process::Command::new(&python)
        .args(["-c", &format!("import {modules}")])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        skip(&format!("no Python with {modules} at {} (run `make setup`)", python.display()));
    }
    ok
}

/// `built`, or the test skips `what`, counted: for the optional C++ shims, which the build
/// leaves out with a warning where their headers are missing.
pub fn shim_built(built: bool, what: &str) -> bool {
    if !built {
        skip(&format!("{what} was not built (see the build warnings)"));
    }
    built
}

/// The neighbour backends to compare. `native` is listed only where its C++ kernels were
/// built: elsewhere it runs the Rust code, and comparing that with itself proves nothing.
pub fn backends() -> Vec<radarmoseve::neighbours::NeighbourBackend> {
    use radarmoseve::neighbours::{NeighbourBackend, NATIVE_AVAILABLE};
    let mut all = vec![NeighbourBackend::Torch, NeighbourBackend::Rust];
    if shim_built(NATIVE_AVAILABLE, "the native neighbour backend (ffi/neighbours.cpp)") {
        all.push(NeighbourBackend::Native);
    }
    all
}

pub fn read(path: &std::path::Path) -> HashMap<String, Tensor> {
    Tensor::read_safetensors(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).into_iter().collect()
}

/// ‖a − b‖ / ‖b‖ (or ‖a‖ where b is all zeros).
pub fn rel_err(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.size(), b.size(), "shapes differ");
    let a = a.to_kind(tch::Kind::Double);
    let b = b.to_kind(tch::Kind::Double);
    let nb = b.norm().double_value(&[]);
    let diff = (&a - &b).norm().double_value(&[]);
    if nb == 0.0 {
        diff
    } else {
        diff / nb
    }
}

pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_radarmoseve"))
}

pub fn tmpdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("radarmoseve-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A synthetic road sequence of `frames` frames written by the binary into `dir/data`.
pub fn synth(dir: &std::path::Path, frames: u32, seed: u64) -> PathBuf {
    synth_with(dir, frames, seed, &[])
}

/// `synth` with more arguments of the command, such as `--difficulty hard`.
#[allow(dead_code)] // not every test binary uses it
pub fn synth_with(dir: &std::path::Path, frames: u32, seed: u64, extra: &[&str]) -> PathBuf {
    let data = dir.join("data");
    let out = std::process::Command::new(bin())
        .args(["synth", "--frames", &frames.to_string(), "--seed", &seed.to_string()])
        .args(extra)
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    data
}

/// A run folder with untrained (randomly initialised) best models of the tiny config.
pub fn make_run(dir: &std::path::Path) -> radarmoseve::config::Config {
    make_run_with(dir, &[])
}

/// The same, with config overrides.
pub fn make_run_with(dir: &std::path::Path, overrides: &[String]) -> radarmoseve::config::Config {
    let tiny = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml"));
    let cfg = radarmoseve::config::Config::load(Some(tiny), overrides).unwrap();
    let run = radarmoseve::run::RunDir { root: dir.to_path_buf() };
    run.bind_config(&cfg, false).unwrap();
    for (task, seed) in [(radarmoseve::task::Task::Eve, 1), (radarmoseve::task::Task::Mos, 2)] {
        tch::manual_seed(seed);
        let m = radarmoseve::model::Model::new(task, &cfg.net(), tch::Device::Cpu);
        radarmoseve::weights::save(&m.vs, &run.best(task)).unwrap();
    }
    cfg
}
