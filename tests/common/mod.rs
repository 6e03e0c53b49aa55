//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::PathBuf;
use tch::Tensor;

/// `../shared` beside the repository, where the golden tensors and real recordings live.
/// Users who clone the project do not have it: tests that need it skip, saying so.
pub fn shared_dir(sub: &str) -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared").join(sub);
    if dir.exists() {
        Some(dir)
    } else {
        eprintln!("SKIPPED: {} is absent (it ships beside the repository, not in it)", dir.display());
        None
    }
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
