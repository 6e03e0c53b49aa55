//! `radarmoseve adapt`: a trained run fine-tuned on a recording without its labels or ego
//! speeds, resumable after a kill, refusing what it cannot adapt to with nothing written;
//! and the dense sensor profile the shift is measured on.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

fn radarmoseve(args: &[String]) -> Output {
    Command::new(common::bin()).args(args).output().unwrap()
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

/// A source run trained stage by stage (tiny config, three EVE epochs, one MOS epoch) on a
/// road sequence of `seed` in `dir`, with the deployed estimator, whose speed is a
/// consistent set's fit (a teacher whose frames the geometry can confirm), and `mos`'s
/// switches: the run, its data, and what the stages said.
fn train_source(dir: &Path, seed: u64, mos: &[&str]) -> (PathBuf, PathBuf, String) {
    let data = common::synth(dir, 200, seed);
    let mut said = String::new();
    for stage in ["train-eve", "compensate", "train-mos"] {
        let mut args = strings(&[
            stage,
            "--config",
            concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml"),
            &format!("data_path={}", data.display()),
            &format!("train.out_dir={}", dir.display()),
            "experiment=source",
            "eve.epoch=3",
            "mos.epoch=1",
            "model.eve_head=doppler_fit",
            "model.eve_estimate=selection",
        ]);
        args.extend(strings(mos));
        let o = radarmoseve(&args);
        assert!(o.status.success(), "{stage}: {}", text(&o));
        said.push_str(&text(&o));
    }
    (dir.join("source"), data, said)
}

/// The source shared by the tests of this file (the paper's MOS head).
fn source() -> &'static (PathBuf, PathBuf) {
    static SOURCE: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    SOURCE.get_or_init(|| {
        let (run, data, _) = train_source(&common::tmpdir("adapt-source"), 31, &[]);
        (run, data)
    })
}

/// A target sequence (another seed) in `dir/data`, with train, val and test blocks.
fn target(dir: &Path) -> PathBuf {
    common::synth_with(dir, 200, 32, &["--set", "block_frames=25"])
}

fn adapt(out: &Path, data: &Path, extra: &[&str]) -> Output {
    let mut args = strings(&["adapt", "--run", &source().0.display().to_string()]);
    args.extend(strings(&["--data", &data.display().to_string(), "--out", &out.display().to_string()]));
    args.extend(strings(&["eve.epoch=2", "mos.epoch=2"]));
    args.extend(strings(extra));
    radarmoseve(&args)
}

/// The files that must match between runs: models, optimizer states, MOS's mean teacher,
/// metrics without timings, and every file of the pseudo-labelled dataset.
fn outputs(run: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for stage in ["eve", "mos"] {
        for f in ["best.safetensors", "last.safetensors", "optimizer.safetensors"] {
            out.push((format!("{stage}/{f}"), std::fs::read(run.join(stage).join(f)).unwrap()));
        }
    }
    out.push(("mos/teacher".into(), std::fs::read(run.join("mos/teacher.safetensors")).unwrap()));
    out.push(("metrics".into(), serde_json::to_vec(&common::metrics_without_timings(run)).unwrap()));
    let labels = PathBuf::from(format!("{}-pseudo-labels", run.display()));
    out.extend(tree(&labels));
    out
}

/// Every file under `dir`, by its relative path, sorted, with its bytes.
fn tree(dir: &Path) -> Vec<(String, Vec<u8>)> {
    common::checksums(dir).into_keys().map(|name| (name.clone(), std::fs::read(dir.join(&name)).unwrap())).collect()
}

/// A copy of a dataset with every label flipped and every speed file wrong.
fn falsified(src: &Path, dst: &Path) {
    for (name, bytes) in tree(src) {
        let path = dst.join(&name);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let text = String::from_utf8(bytes).unwrap();
        let changed = if name.starts_with("points/") {
            text.lines()
                .map(|l| {
                    let (xyzv, label) = l.rsplit_once(' ').unwrap();
                    format!("{xyzv} {}\n", if label == "0" { "252" } else { "0" })
                })
                .collect()
        } else if name.starts_with("speed/") {
            "33.0 0 0\n".to_string()
        } else {
            text
        };
        std::fs::write(path, changed).unwrap();
    }
}

#[test]
fn adapt_trains_from_the_source_on_pseudo_labels_that_never_read_the_targets_own() {
    let dir = common::tmpdir("adapt-run");
    let data = target(&dir);
    let out = dir.join("adapted");
    let o = adapt(&out, &data, &[]);
    assert!(o.status.success(), "{}", text(&o));
    let log = text(&o);
    assert!(log.contains("frames pseudo-labelled") && log.contains("starting from"), "{log}");
    let cfg = std::fs::read_to_string(out.join("config.yaml")).unwrap();
    let source = std::fs::canonicalize(&source().0).unwrap();
    assert!(cfg.contains(&format!("init_from: {}", source.display())), "{cfg}");
    for f in
        ["metrics.jsonl", "eve/best.safetensors", "mos/best.safetensors", "mos/teacher.safetensors", "velocity_pred"]
    {
        assert!(out.join(f).exists(), "{f} missing");
    }
    // MOS trains with the mean teacher, and logs its term; EVE has none.
    assert!(cfg.contains("consistency_weight: 1"), "{cfg}");
    let metrics = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    let consistency: Vec<&str> = metrics.lines().filter(|l| l.contains("train_consistency")).collect();
    assert!(!consistency.is_empty() && consistency.iter().all(|l| l.contains("\"stage\":\"mos\"")), "{metrics}");
    assert!(!out.join("eve/teacher.safetensors").exists());
    assert!(std::fs::read_dir(out.join("tb")).unwrap().count() > 0, "no TensorBoard events");
    // The pseudo-labels: some static, some moving, some unknown (-1); untrusted frames'
    // speeds unknown; and the target's test split left out.
    let labels = PathBuf::from(format!("{}-pseudo-labels", out.display()));
    let record = std::fs::read_to_string(labels.join("adapt.yaml")).unwrap();
    let count = |key: &str| -> usize {
        let line = record.lines().find(|l| l.starts_with(&format!("{key}:"))).unwrap();
        line.split(':').nth(1).unwrap().trim().parse().unwrap()
    };
    assert!(count("static_points") > 0 && count("moving_points") > 0 && count("unknown_points") > 0, "{record}");
    assert!(count("trusted") > 0, "{record}");
    assert_eq!(std::fs::read_to_string(labels.join("test.txt")).unwrap(), "");
    // The same target with every label flipped and every speed wrong gives the same
    // pseudo-labels: neither is read.
    let lying = dir.join("lying");
    falsified(&data, &lying);
    let o = adapt(&dir.join("adapted-lying"), &lying, &["mos.epoch=1", "eve.epoch=1"]);
    assert!(o.status.success(), "{}", text(&o));
    let strip = |v: Vec<(String, Vec<u8>)>| -> Vec<(String, Vec<u8>)> {
        v.into_iter().filter(|(n, _)| n != "adapt.yaml").collect()
    };
    assert!(
        strip(tree(&labels)) == strip(tree(&dir.join("adapted-lying-pseudo-labels"))),
        "the pseudo-labels depend on the target's labels or speeds"
    );
    // Clusters over two frames (the default) label more points moving than one frame's:
    // lone returns that persist.
    let one = dir.join("adapted-one-frame");
    let o = adapt(&one, &data, &["mos.epoch=1", "eve.epoch=1", "--cluster-frames", "1"]);
    assert!(o.status.success(), "{}", text(&o));
    let single = std::fs::read_to_string(PathBuf::from(format!("{}-pseudo-labels/adapt.yaml", one.display()))).unwrap();
    assert!(record.contains("cluster_frames: 2") && single.contains("cluster_frames: 1"), "{record}\n{single}");
    let moving = |r: &str| -> usize {
        r.lines().find_map(|l| l.strip_prefix("moving_points:")).unwrap().trim().parse().unwrap()
    };
    assert!(moving(&single) < moving(&record), "{single}\n{record}");
    // The adapted run is scored on the target's truth and exported like any run.
    let run = out.display().to_string();
    let target = format!("data_path={}", data.display());
    for args in [vec!["compensate", "--run", &run, &target], vec!["evaluate", "--run", &run, &target]] {
        let o = radarmoseve(&strings(&args));
        assert!(o.status.success(), "{args:?}: {}", text(&o));
    }
    let results: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("results-data"))
        .collect();
    assert!(!results.is_empty(), "evaluate on the target wrote no results");
    let o = radarmoseve(&strings(&["export", "--run", &run]));
    assert!(o.status.success(), "{}", text(&o));
    assert!(out.join("export/stream.pt").is_file());
}

/// A source with the deployed MOS (the residual head on the ego-motion's evidence and the
/// points' support) validates its starting threshold as epoch 0 on true labels; adapted,
/// on pseudo-labels that hold the source's own decisions, it does not, and keeps a
/// trained epoch.
#[test]
fn on_pseudo_labels_the_model_mos_starts_from_is_not_a_baseline_it_must_beat() {
    let dir = common::tmpdir("adapt-residual");
    let residual = ["model.mos_evidence=true", "model.mos_head=residual", "model.mos_support=true"];
    let (run, _, said) = train_source(&dir, 33, &residual);
    assert!(said.contains("mos epoch 0 (the threshold"), "{said}");
    let out = dir.join("adapted");
    let mut args = strings(&["adapt", "--run", &run.display().to_string()]);
    let target = target(&dir.join("target"));
    args.extend(strings(&["--data", &target.display().to_string(), "--out", &out.display().to_string()]));
    args.extend(strings(&["eve.epoch=1", "mos.epoch=1"]));
    let o = radarmoseve(&args);
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(!log.contains("mos epoch 0 ("), "{log}");
    let st = radarmoseve::run::RunDir { root: out }.state(radarmoseve::task::Task::Mos).unwrap().unwrap();
    assert_eq!(st.best_epoch, Some(0), "the kept epoch is the trained one: {st:?}");
}

#[test]
fn adapt_refuses_an_empty_target_a_source_without_mos_the_sources_own_data_and_bad_keys_writing_nothing() {
    let dir = common::tmpdir("adapt-refuse");
    let check = |o: Output, out: &Path, want: &str| {
        let t = text(&o);
        assert_eq!(o.status.code(), Some(1), "{t}");
        assert!(t.contains(want), "expected `{want}` in:\n{t}");
        assert!(!out.exists(), "{} was written", out.display());
        assert!(!PathBuf::from(format!("{}-pseudo-labels", out.display())).exists());
    };
    // A dataset with no frames.
    let empty = dir.join("empty");
    std::fs::create_dir_all(empty.join("points")).unwrap();
    std::fs::create_dir_all(empty.join("speed")).unwrap();
    for s in ["train", "val", "test"] {
        std::fs::write(empty.join(format!("{s}.txt")), "").unwrap();
    }
    let out = dir.join("a");
    check(adapt(&out, &empty, &[]), &out, "no frames");
    // The source's own dataset.
    let out = dir.join("b");
    check(adapt(&out, &source().1, &[]), &out, "the source run's own dataset");
    // An override that names no key of the config.
    let out = dir.join("d");
    check(adapt(&out, &target(&dir.join("t")), &["no_such_key=1"]), &out, "no_such_key");
    // A source run without a trained MOS.
    let partial = dir.join("partial");
    for (name, bytes) in tree(&source().0) {
        if !name.starts_with("mos/") {
            let p = partial.join(&name);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, bytes).unwrap();
        }
    }
    let out = dir.join("c");
    let data = target(&dir);
    let mut args = strings(&["adapt", "--run", &partial.display().to_string(), "--data"]);
    args.extend(strings(&[&data.display().to_string(), "--out", &out.display().to_string()]));
    check(radarmoseve(&args), &out, "has no trained mos");
}

#[test]
fn adapt_killed_mid_training_resumes_to_the_same_files() {
    let dir = common::tmpdir("adapt-kill");
    let data = target(&dir);
    let whole = dir.join("whole");
    let o = adapt(&whole, &data, &[]);
    assert!(o.status.success(), "{}", text(&o));
    let killed = dir.join("killed");
    let mut args = strings(&["adapt", "--run", &source().0.display().to_string(), "--data"]);
    args.extend(strings(&[&data.display().to_string(), "--out", &killed.display().to_string()]));
    args.extend(strings(&["eve.epoch=2", "mos.epoch=2"]));
    let mut child =
        Command::new(common::bin()).args(&args).stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap();
    // Killed (SIGKILL, no chance to clean up) once the first MOS epoch is saved.
    let mut seen = String::new();
    {
        use std::io::BufRead;
        let stdout = std::io::BufReader::new(child.stdout.take().unwrap());
        for line in stdout.lines().map_while(Result::ok) {
            seen.push_str(&line);
            seen.push('\n');
            if line.starts_with("mos epoch 1/2") {
                child.kill().unwrap();
                break;
            }
        }
    }
    child.wait().unwrap();
    assert!(seen.contains("mos epoch 1/2"), "the run ended before its first MOS epoch:\n{seen}");
    let mut resume = args.clone();
    resume.push("--resume".into());
    let o = radarmoseve(&resume);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("reusing the pseudo-labels"), "{}", text(&o));
    assert!(outputs(&killed) == outputs(&whole), "the resumed adaptation differs from the uninterrupted one");
}

/// The dense long-range profile: thousands of points a frame out to hundreds of metres,
/// at highway speeds; `meta.yaml` records it; the default sensor writes what it wrote.
#[test]
fn the_dense_sensor_profile_is_dense_long_range_and_recorded() {
    use radarmoseve::commands::calibrate::measure;
    use radarmoseve::data::synth::{generate, Difficulty, Preset, Sensor, SynthParams};
    let dense = SynthParams::new(Preset::Road, Difficulty::Standard, 60, 3).with_sensor(Sensor::Tj4d);
    let c = measure(&generate(&dense).frames);
    assert!(c.points[1] > 1500.0 && c.range[1] > 120.0, "{c:?}");
    let plain = SynthParams::new(Preset::Road, Difficulty::Standard, 60, 3);
    let p = measure(&generate(&plain).frames);
    assert!(p.points[1] < 500.0 && p.range[1] < 80.0, "{p:?}");
    let meta = serde_yaml::to_string(&dense).unwrap();
    assert!(meta.contains("sensor: tj4d") && meta.contains("far_structure"), "{meta}");
    let meta = serde_yaml::to_string(&plain).unwrap();
    assert!(!meta.lines().any(|l| l.starts_with("sensor:") || l.starts_with("far_structure:")), "{meta}");
    let back: SynthParams = serde_yaml::from_str(&serde_yaml::to_string(&dense).unwrap()).unwrap();
    assert_eq!(back, dense);
}

/// The settings that existed before the sensor profiles write the bytes they wrote: an
/// FNV-1a hash over every file (sorted by path) of road and water, standard and hard, 120
/// frames at seed 7, taken from the binary before the profiles were added.
#[test]
fn the_existing_synthetic_settings_keep_their_bytes() {
    let dir = common::tmpdir("synth-bytes");
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (preset, difficulty) in [("road", "standard"), ("road", "hard"), ("water", "standard"), ("water", "hard")] {
        let out = dir.join(format!("{preset}-{difficulty}"));
        let o = radarmoseve(&strings(&[
            "synth",
            "--out",
            &out.display().to_string(),
            "--preset",
            preset,
            "--difficulty",
            difficulty,
            "--frames",
            "120",
            "--seed",
            "7",
        ]));
        assert!(o.status.success(), "{}", text(&o));
        for (name, bytes) in tree(&out) {
            for b in name.bytes().chain(bytes) {
                h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
            }
        }
    }
    assert_eq!(h, 0x5f2f_f4eb_f967_130e, "a generated dataset of an existing setting changed");
}
