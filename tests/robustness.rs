//! The project tried as a hostile user would: interrupted saves, concurrent writers, bad
//! splits and speeds, undefined metrics, planted Python modules, links into the dataset,
//! names that escape the run folder, and malformed or random input to every reader.
//! Each case checks the exit status, that the message names the file, key or line, and
//! that nothing outside the intended output changed.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn synth(dir: &Path, frames: u32) -> PathBuf {
    common::synth(dir, frames, 4)
}

fn tiny(data: &Path, runs: &Path, extra: &[&str]) -> Vec<String> {
    let mut args = vec![
        "--config".to_string(),
        concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml").to_string(),
        format!("data_path={}", data.display()),
        format!("train.out_dir={}", runs.display()),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

fn run_env(cmd: &str, args: &[String], env: &[(&str, String)]) -> Output {
    let mut c = Command::new(common::bin());
    c.arg(cmd).args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// Exit 1 with a message (not a panic's 101), and the message.
fn refused(o: &Output) -> String {
    assert_eq!(o.status.code(), Some(1), "expected a clear refusal, got {:?}:\n{}", o.status, text(o));
    text(o)
}

use common::checksums;

fn stage_files(run: &Path) -> Vec<(String, Vec<u8>)> {
    ["last.safetensors", "best.safetensors", "optimizer.safetensors"]
        .iter()
        .map(|f| (f.to_string(), std::fs::read(run.join("eve").join(f)).unwrap()))
        .collect()
}

#[test]
fn a_save_that_fails_at_any_of_its_writes_resumes_exactly() {
    if !common::fault_hook() {
        return;
    }
    let dir = common::tmpdir("robust-save");
    let data = synth(&dir, 160);
    let runs = dir.join("runs");
    let base = tiny(&data, &runs, &["eve.epoch=2", "step_size=1"]);
    let with = |name: &str| [base.clone(), vec![format!("experiment={name}")]].concat();
    let o = run_env("train-eve", &with("whole"), &[]);
    assert!(o.status.success(), "{}", text(&o));
    let (want_files, want_metrics) =
        (stage_files(&runs.join("whole")), common::metrics_without_timings(&runs.join("whole")));
    // Writes: config.yaml, then per epoch last, optimizer, (best,) state.json and
    // metrics.jsonl, then the finished state. Fail each write of epoch 2 in turn.
    let mut failed = 0;
    for n in 7..=14 {
        let name = format!("fail{n}");
        let o = run_env("train-eve", &with(&name), &[("RADARMOSEVE_FAIL_WRITE", n.to_string())]);
        if o.status.success() {
            continue; // fewer writes than n
        }
        failed += 1;
        assert!(text(&o).contains("injected failure"), "{}", text(&o));
        let o = run_env("train-eve", &[with(&name), vec!["--resume".into()]].concat(), &[]);
        assert!(o.status.success(), "resume after a failed write {n}:\n{}", text(&o));
        let run = runs.join(&name);
        assert_eq!(stage_files(&run), want_files, "write {n}: the checkpoints differ from an uninterrupted run");
        assert_eq!(common::metrics_without_timings(&run), want_metrics, "write {n}: metrics.jsonl differs");
        let left: Vec<_> = std::fs::read_dir(run.join("eve")).unwrap().flatten().map(|e| e.file_name()).collect();
        assert!(left.iter().all(|f| !f.to_string_lossy().ends_with(".new")), "write {n}: staged files left: {left:?}");
    }
    assert!(failed >= 5, "only {failed} of the epoch-2 writes were interrupted");
}

#[test]
fn a_checkpoint_that_does_not_match_its_state_is_refused_and_force_starts_over() {
    let dir = common::tmpdir("robust-mismatch");
    let data = synth(&dir, 120);
    let runs = dir.join("runs");
    let args = tiny(&data, &runs, &["eve.epoch=2"]);
    assert!(run_env("train-eve", &[args.clone(), vec!["eve.epoch=1".into()]].concat(), &[]).status.success());
    // Another epoch's weights in place of `last`: the set no longer matches state.json.
    let run = runs.join("tiny");
    std::fs::copy(run.join("eve/optimizer.safetensors"), run.join("eve/last.safetensors")).unwrap();
    let e =
        refused(&run_env("train-eve", &[args.clone(), vec!["eve.epoch=1".into(), "--resume".into()]].concat(), &[]));
    assert!(e.contains("last.safetensors") && e.contains("does not match") && e.contains("--force"), "{e}");
    let o = run_env("train-eve", &[args, vec!["eve.epoch=1".into(), "--force".into()]].concat(), &[]);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn a_second_writer_of_a_run_folder_is_refused_with_the_holder_named() {
    let dir = common::tmpdir("robust-lock");
    let data = synth(&dir, 120);
    let runs = dir.join("runs");
    let run = radarmoseve::run::RunDir { root: runs.join("tiny") };
    let lock = run.lock().unwrap();
    let before = checksums(&run.root);
    let e = refused(&run_env("pipeline", &tiny(&data, &runs, &[]), &[]));
    assert!(e.contains("is in use by process") && e.contains(&std::process::id().to_string()), "{e}");
    assert_eq!(checksums(&run.root), before, "the refused writer changed the run folder");
    drop(lock);
    // The lock file of a process that has ended (killed, say) never blocks: plant one
    // naming a process that has exited.
    let mut ended = Command::new("true").spawn().unwrap();
    let dead = ended.id();
    ended.wait().unwrap();
    std::fs::write(run.root.join(".lock"), dead.to_string()).unwrap();
    let o = run_env("train-eve", &tiny(&data, &runs, &["eve.epoch=1"]), &[]);
    assert!(o.status.success(), "the lock of ended process {dead} blocked:\n{}", text(&o));
    // Export reads checkpoints a training process may be rewriting: it takes the lock too.
    let lock = run.lock().unwrap();
    let e = refused(&run_env("export", &["--run".into(), run.root.display().to_string()], &[]));
    assert!(e.contains("is in use by process"), "{e}");
    assert!(!run.root.join("export").exists());
    drop(lock);
}

#[test]
fn experiment_names_stay_inside_the_output_folder() {
    let dir = common::tmpdir("robust-name");
    let runs = dir.join("runs");
    for name in ["../../x", "a/b", "..", "''"] {
        let e = refused(&run_env("train-eve", &tiny(&dir, &runs, &[&format!("experiment={name}")]), &[]));
        assert!(e.contains("experiment") && e.contains("one folder name"), "{name}: {e}");
    }
    assert!(!runs.exists() && !dir.join("x").exists());
}

#[test]
fn duplicate_and_overlapping_split_entries_are_refused_and_long_speed_files_counted() {
    let dir = common::tmpdir("robust-splits");
    let data = synth(&dir, 60);
    let stats = |d: &Path| run_env("data", &["stats".into(), d.display().to_string()], &[]);
    let train = std::fs::read_to_string(data.join("train.txt")).unwrap();
    let first = train.lines().next().unwrap().to_string();

    let twice = dir.join("twice");
    copy_dataset(&data, &twice);
    std::fs::write(twice.join("train.txt"), format!("{train}{first}\n")).unwrap();
    let e = refused(&stats(&twice));
    let n = train.lines().count() + 1;
    assert!(e.contains(&format!("train.txt:{n}")) && e.contains("listed again") && e.contains("train.txt:1"), "{e}");

    let leak = dir.join("leak");
    copy_dataset(&data, &leak);
    let val = std::fs::read_to_string(leak.join("val.txt")).unwrap();
    std::fs::write(leak.join("val.txt"), format!("{first}\n{val}")).unwrap();
    let e = refused(&stats(&leak));
    assert!(e.contains("val.txt:1") && e.contains("listed again") && e.contains("train.txt:1"), "{e}");

    let long = dir.join("long");
    copy_dataset(&data, &long);
    for n in [0, 1, 2] {
        let p = long.join("speed").join(format!("{n:06}.txt"));
        let s = std::fs::read_to_string(&p).unwrap();
        let forward = s.split_whitespace().next().unwrap().to_string();
        std::fs::write(&p, format!("{forward} 2.0\n")).unwrap();
    }
    let o = stats(&long);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("3 speed files hold neither 1 nor 3 numbers"), "{}", text(&o));
}

fn copy_dataset(src: &Path, dst: &Path) {
    for sub in ["", "points", "speed"] {
        std::fs::create_dir_all(dst.join(sub)).unwrap();
        for e in std::fs::read_dir(src.join(sub)).unwrap().flatten() {
            if e.path().is_file() {
                std::fs::copy(e.path(), dst.join(sub).join(e.file_name())).unwrap();
            }
        }
    }
}

#[test]
fn an_empty_val_split_leaves_a_run_that_resumes_and_restarts() {
    let dir = common::tmpdir("robust-noval");
    let data = synth(&dir, 120);
    std::fs::write(data.join("val.txt"), "").unwrap();
    let runs = dir.join("runs");
    let args = tiny(&data, &runs, &["eve.epoch=1"]);
    let o = run_env("train-eve", &args, &[]);
    assert!(o.status.success() && text(&o).contains("no val pairs"), "{}", text(&o));
    let state = std::fs::read_to_string(runs.join("tiny/eve/state.json")).unwrap();
    assert!(state.contains("null"), "undefined metrics are stored as null: {state}");
    for extra in [vec![], vec!["--resume".to_string()], vec!["--force".to_string()]] {
        let o = run_env("train-eve", &[args.clone(), extra.clone()].concat(), &[]);
        assert!(o.status.success(), "{extra:?}: {}", text(&o));
    }
}

#[test]
fn a_failed_start_does_not_bind_the_experiment_name() {
    let dir = common::tmpdir("robust-failed-start");
    let data = synth(&dir, 120);
    let runs = dir.join("runs");
    let e = refused(&run_env("train-eve", &tiny(&dir.join("nonexistent"), &runs, &["eve.epoch=1"]), &[]));
    assert!(e.contains("nonexistent"), "{e}");
    assert!(!runs.join("tiny/config.yaml").exists());
    let o = run_env("train-eve", &tiny(&data, &runs, &["eve.epoch=1"]), &[]);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn temporaries_of_ended_processes_are_swept() {
    let dir = common::tmpdir("robust-sweep");
    let data = synth(&dir, 120);
    let runs = dir.join("runs");
    // No process has a number this large (pid_max is at most 2^22).
    let stale = runs.join("tiny/velocity_pred.tmp4999999");
    std::fs::create_dir_all(stale.join("inner")).unwrap();
    let o = run_env("train-eve", &tiny(&data, &runs, &["eve.epoch=1"]), &[]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(!stale.exists() && text(&o).contains("left by process 4999999"), "{}", text(&o));
}

#[test]
fn outputs_through_a_link_into_the_source_are_refused() {
    let dir = common::tmpdir("robust-links");
    let data = synth(&dir, 30);
    std::os::unix::fs::symlink(data.join("points"), dir.join("link")).unwrap();
    let before = checksums(&data);
    let args = ["--from", "moseve"].iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let to = dir.join("link/sub");
    let e = refused(&run_env(
        "convert",
        &[args, vec![data.display().to_string(), "--to".into(), to.display().to_string()]].concat(),
        &[],
    ));
    assert!(e.contains("never writes into the source"), "{e}");
    assert_eq!(checksums(&data), before);
    // synth into a dataset, directly and through the link.
    for inside in [data.join("points/sub"), to] {
        let args = ["--frames", "5", "--out", &inside.display().to_string()].map(String::from);
        let e = refused(&run_env("synth", &args, &[]));
        assert!(e.contains("never writes into a dataset"), "{e}");
        assert_eq!(checksums(&data), before);
    }
}

#[test]
fn import_runs_no_python_module_from_the_working_folder() {
    if !common::python_with("torch, safetensors") {
        return;
    }
    let dir = common::tmpdir("robust-planted");
    let marker = dir.join("planted-ran");
    for module in ["safetensors.py", "torch.py"] {
        std::fs::write(dir.join(module), format!("open({:?}, 'w').write('ran')\n", marker.display().to_string()))
            .unwrap();
    }
    std::fs::write(dir.join("x.pth"), b"not a checkpoint").unwrap();
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml");
    let o = Command::new(common::bin())
        .current_dir(&dir)
        .args(["import", "--task", "eve", "--from", "x.pth", "--to", "x.safetensors", "--config", cfg])
        .output()
        .unwrap();
    assert!(!o.status.success(), "{}", text(&o));
    assert!(!marker.exists(), "a module from the working folder ran");
    // The real torch read the file and refused it: the failure is the unpickling error,
    // not a missing or planted module.
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("cannot convert x.pth") && e.contains("UnpicklingError"), "{e}");
}

#[test]
fn forward_checks_its_inputs_instead_of_panicking() {
    let dir = common::tmpdir("robust-forward");
    let cfg = radarmoseve::config::Config::load(
        Some(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml"))),
        &[],
    )
    .unwrap();
    let model = radarmoseve::model::Model::new(radarmoseve::task::Task::Eve, &cfg.net(), tch::Device::Cpu);
    let w = dir.join("w.safetensors");
    radarmoseve::weights::save(&model.vs, &w).unwrap();
    let n = cfg.num_point;
    let ok = || tch::Tensor::ones([2, n, 4], (tch::Kind::Float, tch::Device::Cpu));
    let cases: Vec<(&str, tch::Tensor, tch::Tensor, &str)> = vec![
        ("batch", ok(), tch::Tensor::ones([3, n, 4], (tch::Kind::Float, tch::Device::Cpu)), "batch size"),
        ("double", ok().to_kind(tch::Kind::Double), ok(), "float32"),
        ("int", ok(), ok().to_kind(tch::Kind::Int64), "float32"),
        ("nan", ok() * f64::NAN, ok(), "NaN"),
        ("odd", tch::Tensor::ones([2, 7, 4], (tch::Kind::Float, tch::Device::Cpu)), ok(), "positive multiple"),
    ];
    for (name, x1, x2, want) in cases {
        let inputs = dir.join(format!("{name}.safetensors"));
        tch::Tensor::write_safetensors(&[("x1", &x1), ("x2", &x2)], &inputs).unwrap();
        let o = Command::new(common::bin())
            .args(["forward", "--task", "eve", "--config", concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml")])
            .arg("--weights")
            .arg(&w)
            .arg("--inputs")
            .arg(&inputs)
            .arg("--output")
            .arg(dir.join(format!("{name}.out")))
            .output()
            .unwrap();
        let e = refused(&o);
        assert!(e.contains(want) && e.contains(&format!("{name}.safetensors")), "{name}: {e}");
    }
}

#[test]
fn deeply_nested_or_huge_configs_are_refused() {
    let dir = common::tmpdir("robust-nested");
    let nested = dir.join("nested.yaml");
    std::fs::write(&nested, format!("model: {}{}", "[".repeat(100_000), "]".repeat(100_000))).unwrap();
    // Refused, not parsed: a hang (or a stack overflow) fails here, bounded generously.
    let (tx, rx) = std::sync::mpsc::channel();
    let path = nested.clone();
    std::thread::spawn(move || {
        tx.send(format!("{:#}", radarmoseve::config::Config::load(Some(&path), &[]).unwrap_err()))
    });
    let e =
        rx.recv_timeout(std::time::Duration::from_secs(120)).expect("the nested config was not refused within 120 s");
    assert!(e.contains("nested.yaml") && e.contains("nested deeper"), "{e}");
    let open = dir.join("open.yaml");
    std::fs::write(&open, "seed: 1\nmodel:\n  nneighbor: [16\n").unwrap();
    let e = format!("{:#}", radarmoseve::config::Config::load(Some(&open), &[]).unwrap_err());
    assert!(e.contains("open.yaml: not valid YAML") && e.contains("line"), "an unclosed [ is a syntax error: {e}");
    let e = format!("{:#}", radarmoseve::config::Config::load(None, &["seed=abc".into()]).unwrap_err());
    assert!(e.contains("with overrides `seed=abc`"), "an override's error names the override: {e}");
}

#[test]
fn a_lock_that_is_a_link_is_refused_and_its_target_untouched() {
    let dir = common::tmpdir("robust-lock-link");
    let data = synth(&dir, 120);
    let runs = dir.join("runs");
    let victim = dir.join("victim.txt");
    std::fs::write(&victim, "precious").unwrap();
    std::fs::create_dir_all(runs.join("tiny")).unwrap();
    std::os::unix::fs::symlink(&victim, runs.join("tiny/.lock")).unwrap();
    let e = refused(&run_env("train-eve", &tiny(&data, &runs, &["eve.epoch=1"]), &[]));
    assert!(e.contains(".lock") && e.contains("not a plain file"), "{e}");
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious", "the link's target was written");
}

#[test]
fn hydra_defaults_resolve_only_inside_the_config_folder() {
    use radarmoseve::config::Config;
    let dir = common::tmpdir("robust-hydra");
    let conf = dir.join("config");
    std::fs::create_dir_all(conf.join("model")).unwrap();
    // A file outside the config folder, reachable by a path or through a link.
    std::fs::write(dir.join("evil.yaml"), "nneighbor: 3\n").unwrap();
    std::os::unix::fs::symlink(dir.join("evil.yaml"), conf.join("model/linked.yaml")).unwrap();
    std::fs::write(conf.join("model/EVE.yaml"), "nneighbor: 8\n").unwrap();
    let load = |entry: &str| {
        let file = conf.join("eve.yaml");
        std::fs::write(&file, format!("defaults:\n  - model: {entry}\nnum_point: 128\n")).unwrap();
        Config::load(Some(&file), &[]).map_err(|e| format!("{e:#}"))
    };
    assert_eq!(load("EVE").unwrap().model.nneighbor, 8, "an option of the group folder is read");
    let outside = dir.join("evil").display().to_string();
    for entry in ["../../evil", "../evil", outside.as_str()] {
        let e = load(entry).unwrap_err();
        assert!(e.contains("defaults") && e.contains("a path is not allowed"), "{entry}: {e}");
    }
    let e = load("linked").unwrap_err();
    assert!(e.contains("leads outside") && e.contains("refused"), "{e}");
}

#[test]
fn sizes_and_baseline_values_out_of_range_are_refused_before_anything_runs() {
    use radarmoseve::config::Config;
    for (set, want) in [
        ("num_threads=2147483648", "num_threads = 2147483648: at most 1024"),
        ("num_point=1099511627776", "num_point = 1099511627776: at most"),
        ("batch_size=100000", "batch_size = 100000: at most"),
        ("model.transformer_dim=1000000", "model.transformer_dim = 1000000: at most"),
        ("data.frame_rate_hz=0", "data.frame_rate_hz = 0"),
        ("baselines.mos_threshold=.nan", "baselines.mos_threshold = NaN"),
        ("baselines.icp_max_distance=.nan", "baselines.icp_max_distance = NaN"),
        ("baselines.icp_iterations=0", "baselines.icp_iterations = 0"),
    ] {
        let e = format!("{:#}", Config::load(None, &[set.into()]).unwrap_err());
        assert!(e.contains(want), "{set}: {e}");
    }
}

#[test]
fn zero_votes_are_refused_rather_than_taken_as_one() {
    let o = Command::new(common::bin())
        .args(["infer", "--run", "r", "--data", "d", "--out", "o", "--frames", "--votes", "0"])
        .output()
        .unwrap();
    // clap's usage error: exit 2 with the value named.
    let e = text(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("--votes") && e.contains("'0'"), "{e}");
}

#[test]
fn runs_and_exports_never_write_into_or_around_a_dataset() {
    let dir = common::tmpdir("robust-run-in-data");
    let data = synth(&dir, 120);
    let before = checksums(&data);
    // A run folder inside the dataset, equal to it, and one holding it.
    for (out_dir, experiment) in [
        (data.clone(), "dc".to_string()),
        (dir.clone(), "data".to_string()),
        (dir.parent().unwrap().to_path_buf(), dir.file_name().unwrap().to_string_lossy().into_owned()),
    ] {
        let e = refused(&run_env(
            "train-eve",
            &tiny(&data, &out_dir, &["eve.epoch=1", &format!("experiment={experiment}")]),
            &[],
        ));
        assert!(e.contains("overlap") && e.contains("never writes into a dataset"), "{experiment}: {e}");
    }
    assert_eq!(checksums(&data), before, "the dataset changed");
    // export reads a run's config before writing anything: one beside the dataset, asked
    // to write into it.
    let run = dir.join("runs/r");
    std::fs::create_dir_all(&run).unwrap();
    let cfg = radarmoseve::config::Config::load(None, &[format!("data_path={}", data.display())]).unwrap();
    cfg.save(&run.join("config.yaml")).unwrap();
    let o = Command::new(common::bin())
        .arg("export")
        .arg("--run")
        .arg(&run)
        .arg("--out")
        .arg(data.join("exp"))
        .output()
        .unwrap();
    let e = refused(&o);
    assert!(e.contains("overlap") && e.contains("export"), "{e}");
    assert_eq!(checksums(&data), before, "export wrote into the dataset");
    // Nor into any other dataset: a run folder that is a link to one, or an export into one.
    let other = dir.join("other");
    copy_dataset(&data, &other);
    let other_before = checksums(&other);
    let runs = dir.join("runs2");
    std::fs::create_dir_all(&runs).unwrap();
    std::os::unix::fs::symlink(&other, runs.join("lnk")).unwrap();
    let e = refused(&run_env("train-eve", &tiny(&data, &runs, &["eve.epoch=1", "experiment=lnk"]), &[]));
    assert!(e.contains("inside the dataset") && e.contains("a run never writes into a dataset"), "{e}");
    let o =
        Command::new(common::bin()).arg("export").arg("--run").arg(&run).arg("--out").arg(other.join("exp")).output();
    let e = refused(&o.unwrap());
    assert!(e.contains("inside the dataset") && e.contains("export never writes"), "{e}");
    assert_eq!(checksums(&other), other_before, "a run or an export wrote into another dataset");
}

/// A velocity folder changed after the velocity pass (a prediction deleted, added or
/// edited) is refused with the file named before MOS trains on it, rather than training
/// on one pair fewer.
#[test]
fn a_velocity_folder_that_differs_from_its_manifest_is_refused() {
    let dir = common::tmpdir("robust-velocities");
    let data = synth(&dir, 120);
    let runs = dir.join("runs");
    let args = tiny(&data, &runs, &["eve.epoch=1", "mos.epoch=1"]);
    for stage in ["train-eve", "compensate"] {
        let o = run_env(stage, &args, &[]);
        assert!(o.status.success(), "{stage}: {}", text(&o));
    }
    let pred = runs.join("tiny/velocity_pred");
    let first = std::fs::read_dir(&pred)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_stem().is_some_and(|s| s.to_string_lossy().parse::<u32>().is_ok()))
        .min()
        .unwrap();
    let original = std::fs::read(&first).unwrap();
    let name = first.file_name().unwrap().to_string_lossy().into_owned();
    let cases: [(&str, &dyn Fn(), &str); 3] = [
        ("deleted", &|| std::fs::remove_file(&first).unwrap(), "missing (listed in MANIFEST)"),
        ("edited", &|| std::fs::write(&first, "99.0\n").unwrap(), "changed since the velocity pass wrote it"),
        ("added", &|| std::fs::write(pred.join("999999.txt"), "1.0\n").unwrap(), "not written by the velocity pass"),
    ];
    for (what, change, message) in cases {
        change();
        let e = refused(&run_env("train-mos", &args, &[]));
        let file = if what == "added" { "999999.txt" } else { name.as_str() };
        assert!(e.contains(message) && e.contains(file) && e.contains("compensate --force"), "{what}: {e}");
        assert!(!runs.join("tiny/mos/best.safetensors").exists(), "{what}: MOS did not train");
        let _ = std::fs::remove_file(pred.join("999999.txt"));
        std::fs::write(&first, &original).unwrap();
    }
    let o = run_env("train-mos", &args, &[]);
    assert!(o.status.success(), "the restored folder passes: {}", text(&o));
}

/// A run folder copied to another `train.out_dir` (and experiment name) goes on there:
/// its finished stage is found, the next stage runs in the copy, the original is untouched.
#[test]
fn a_run_copied_elsewhere_resumes_there() {
    let dir = common::tmpdir("robust-moved");
    let data = synth(&dir, 120);
    let (a, b) = (dir.join("a"), dir.join("b"));
    let o = run_env("train-eve", &tiny(&data, &a, &["eve.epoch=1"]), &[]);
    assert!(o.status.success(), "{}", text(&o));
    std::fs::create_dir_all(&b).unwrap();
    let o = Command::new("cp").arg("-r").arg(a.join("tiny")).arg(b.join("copy")).output().unwrap();
    assert!(o.status.success());
    let before = checksums(&a);
    let args = tiny(&data, &b, &["eve.epoch=1", "experiment=copy"]);
    let o = run_env("train-eve", &args, &[]);
    assert!(o.status.success() && text(&o).contains("finished earlier"), "{}", text(&o));
    let o = run_env("compensate", &args, &[]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(b.join("copy/velocity_pred/MANIFEST").exists());
    let saved = std::fs::read_to_string(b.join("copy/config.yaml")).unwrap();
    assert!(saved.contains(&b.display().to_string()) && saved.contains("experiment: copy"), "{saved}");
    assert_eq!(checksums(&a), before, "the original run is untouched");
}
