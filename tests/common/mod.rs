//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::PathBuf;
use tch::Tensor;

/// metrics.jsonl's wall-clock fields, which differ between identical runs.
const TIMING_KEYS: [&str; 4] = ["epoch_time_s", "train_samples_per_s", "data_wait_s", "val_time_s"];

/// A run's metrics.jsonl without the wall-clock fields: what identical runs share.
#[allow(dead_code)] // not every test binary uses it
pub fn metrics_without_timings(run: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            for k in TIMING_KEYS {
                v.as_object_mut().unwrap().remove(k);
            }
            v
        })
        .collect()
}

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

/// Whether this test build has the write-failure hook (`--features fault-injection`, as
/// `make test` builds it); a plain `cargo test` skips what needs it, counted.
pub fn fault_hook() -> bool {
    if cfg!(feature = "fault-injection") {
        return true;
    }
    skip("needs the write-failure hook: cargo test --features fault-injection (make test)");
    false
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
    let python = radarmoseve::python::Python::find().program;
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

/// Gives a run made by `make_run_with` a learned selection, as its velocity pass would:
/// a scorer that prefers the largest set and the sets that explain the most of the frame,
/// in a sealed `velocity_pred/`.
pub fn write_selector(run: &std::path::Path, cfg: &radarmoseve::config::Config) {
    use radarmoseve::egomotion::select::{Scorer, Selector, CHOSEN, FEATURES};
    let mut weights = vec![0.0; FEATURES];
    (weights[2], weights[11], weights[13]) = (4.0, 4.0, -4.0);
    let scorer = Scorer {
        mean: vec![0.0; FEATURES],
        scale: vec![1.0; FEATURES],
        weights,
        sigma_scale: [1.0; CHOSEN],
        sparse_scale: None,
        temperature: 1.0,
        tail: 1.0,
        floor: 0.0,
        domain: None,
    };
    let selector = Selector { sets: radarmoseve::predict::selection::sets(cfg), scorer, network_sigma: 0.5 };
    let dir = radarmoseve::run::RunDir { root: run.to_path_buf() }.velocity_pred();
    std::fs::create_dir_all(&dir).unwrap();
    radarmoseve::run::RunDir::write_selector(&dir, &selector).unwrap();
    radarmoseve::run::RunDir::seal_velocities(&dir).unwrap();
}

/// The arguments that run the `#[ignore]`d test `worker` of the current test binary alone,
/// as a helper process that another test starts.
pub fn worker_args(worker: &str) -> Vec<String> {
    [worker, "--exact", "--ignored", "--nocapture", "--test-threads", "1"].map(String::from).to_vec()
}

/// The memory limit the fuzzing suites run under: every private writable mapping of the
/// process together (heap, anonymous maps, thread stacks), as RLIMIT_DATA counts them.
pub const FUZZ_MEMORY_LIMIT: u64 = 2 << 30;

/// Runs the `#[ignore]`d test `worker` of this test binary in a child process whose data
/// memory is limited to [`FUZZ_MEMORY_LIMIT`], failing past `limit` seconds; returns the
/// child's output and its peak resident memory (bytes). An allocation past the limit
/// fails in the child (Rust aborts on it), so a suite that passes stayed within it.
pub fn run_memory_limited(worker: &str, limit: std::time::Duration) -> (String, u64) {
    use std::os::unix::process::CommandExt;
    let mut cmd = std::process::Command::new(std::env::current_exe().unwrap());
    cmd.args(worker_args(worker))
        .env("RADARMOSEVE_FUZZ_WORKER", "1")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    // SAFETY: only setrlimit, async-signal-safe, runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let l = libc::rlimit { rlim_cur: FUZZ_MEMORY_LIMIT, rlim_max: FUZZ_MEMORY_LIMIT };
            if libc::setrlimit(libc::RLIMIT_DATA, &l) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        })
    };
    // Reaped by wait4 below, which clippy does not see.
    #[allow(clippy::zombie_processes)]
    let mut child = cmd.spawn().unwrap();
    let (out, err) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
    fn drain(mut r: impl std::io::Read + Send + 'static) -> std::thread::JoinHandle<String> {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = r.read_to_string(&mut s);
            s
        })
    }
    let (out, err) = (drain(out), drain(err));
    let text = move || out.join().unwrap() + &err.join().unwrap();
    let deadline = std::time::Instant::now() + limit;
    let pid = child.id() as libc::pid_t;
    // wait4 rather than Child::wait: it gives this child's own peak memory, not the largest
    // of every child of the test process.
    // SAFETY: a zeroed rusage is a valid value for wait4 to fill.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let mut raw = 0;
    loop {
        // SAFETY: `pid` is this unreaped child; both out-pointers are valid.
        let done = unsafe { libc::wait4(pid, &mut raw, libc::WNOHANG, &mut usage) };
        if done == pid {
            break;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{worker} ran past {limit:?}:\n{}", text());
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let status = <std::process::ExitStatus as std::os::unix::process::ExitStatusExt>::from_raw(raw);
    let text = text();
    assert!(
        status.success(),
        "{worker} failed under a {} MiB memory limit ({status}):\n{text}",
        FUZZ_MEMORY_LIMIT >> 20
    );
    let peak = usage.ru_maxrss as u64 * 1024;
    (text, peak)
}

/// Inside a memory-limited worker: the limit is in force (an allocation past it is
/// refused), so that passing proves the bound. Outside one (the worker run by hand) it
/// says so and checks nothing.
pub fn assert_memory_limited() {
    if std::env::var("RADARMOSEVE_FUZZ_WORKER").is_err() {
        eprintln!("not under the fuzzing memory limit (run through its parent test for that)");
        return;
    }
    let mut probe: Vec<u8> = Vec::new();
    assert!(
        probe.try_reserve_exact(FUZZ_MEMORY_LIMIT as usize + (256 << 20)).is_err(),
        "the memory limit is not in force"
    );
}

/// Every file under `dir` (its path relative to `dir`) with its content hash, to show that
/// nothing changed or that two folders hold the same files.
#[allow(dead_code)] // not every test binary uses it
pub fn checksums(dir: &std::path::Path) -> std::collections::BTreeMap<String, String> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let name = p.strip_prefix(dir).unwrap().display().to_string();
                out.insert(name, radarmoseve::fsutil::content_hash(&p).unwrap());
            }
        }
    }
    out
}
