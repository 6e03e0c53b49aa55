//! Config files, overrides and the errors a user sees for bad ones.

use radarmoseve::config::Config;
use radarmoseve::neighbours::{FpsStart, NeighbourBackend};
use radarmoseve::task::Task;
use std::path::{Path, PathBuf};

fn configs() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs")
}

fn err(file: Option<&Path>, overrides: &[&str]) -> String {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    format!("{:#}", Config::load(file, &o).expect_err("config should be rejected"))
}

fn write(name: &str, text: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("radarmoseve-cfg-{}-{name}.yaml", std::process::id()));
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn shipped_configs_hold_the_paper_values() {
    let eve = Config::load(Some(&configs().join("paper.yaml")), &[]).unwrap();
    assert_eq!((eve.batch_size, eve.num_point, eve.seed), (4, 512, 3108));
    assert_eq!((eve.learning_rate, eve.weight_decay, eve.lr_decay), (1e-3, 1e-3, 0.5));
    assert_eq!((eve.model.nneighbor, eve.model.nblocks, eve.model.transformer_dim), (16, 2, 512));
    // One pipeline runs both of the paper's schedules: EVE 60 epochs, step 20; MOS 50, step 10.
    let (e, m) = (eve.stage(Task::Eve), eve.stage(Task::Mos));
    assert_eq!((e.epochs, e.step_size, e.learning_rate, e.batch_size), (60, 20, 1e-3, 4));
    assert_eq!((m.epochs, m.step_size, m.learning_rate, m.batch_size), (50, 10, 1e-3, 4));
    let tiny = Config::load(Some(&configs().join("tiny.yaml")), &[]).unwrap();
    assert!(tiny.model.transformer_dim < eve.model.transformer_dim);
}

#[test]
fn allocator_cache_takes_a_switch_or_a_size() {
    use radarmoseve::device::AllocatorCache;
    let load = |v: &str| Config::load(None, &[format!("allocator_cache={v}")]);
    assert_eq!(load("false").unwrap().allocator_cache, AllocatorCache::Off);
    assert_eq!(load("true").unwrap().allocator_cache, AllocatorCache::Unbounded);
    assert_eq!(load("256").unwrap().allocator_cache, AllocatorCache::Bounded { mib: 256 });
    let cfg = load("256").unwrap();
    assert_eq!(Config::load(Some(&write("cache", &cfg.to_yaml())), &[]).unwrap(), cfg, "round trip");
    for (bad, said) in [("0", "write `false`"), ("-3", "a size in MiB"), ("lots", "a size in MiB")] {
        let e = err(None, &[&format!("allocator_cache={bad}")]);
        assert!(e.contains("allocator_cache") && e.contains(said), "{bad}: {e}");
    }
}

#[test]
fn overrides_set_nested_keys_with_their_types() {
    let o = [
        "model.transformer_dim=128",
        "batch_size=8",
        "model.fps_start=first",
        "model.neighbours=native",
        "learning_rate=5e-4",
    ];
    let o: Vec<String> = o.iter().map(|s| s.to_string()).collect();
    let cfg = Config::load(Some(&configs().join("paper.yaml")), &o).unwrap();
    assert_eq!(cfg.model.transformer_dim, 128);
    assert_eq!(cfg.batch_size, 8);
    assert_eq!(cfg.model.fps_start, FpsStart::First);
    assert_eq!(cfg.model.neighbours, NeighbourBackend::Native);
    assert_eq!(cfg.learning_rate, 5e-4);
    // Later overrides win, and the resolved config round-trips through YAML.
    let again = Config::load(Some(&write("round", &cfg.to_yaml())), &[]).unwrap();
    assert_eq!(again, cfg);
}

#[test]
fn unknown_keys_name_the_key_and_the_allowed_ones() {
    let e = err(Some(&configs().join("paper.yaml")), &["model.nneighbour=8"]);
    assert!(e.contains("model.nneighbour") && e.contains("`nneighbor`"), "{e}");
    let e = err(Some(&write("unknown", "num_point: 512\nmodell:\n  nneighbor: 3\n")), &[]);
    assert!(e.contains("`modell`") && e.contains("line 2"), "{e}");
}

#[test]
fn wrong_types_name_the_key_file_and_line() {
    let f = write("type", "num_point: 512\nmodel:\n  nneighbor: sixteen\n");
    let e = err(Some(&f), &[]);
    assert!(e.contains(&f.display().to_string()) && e.contains("model.nneighbor") && e.contains("line 3"), "{e}");
    let e = err(None, &["batch_size=abc"]);
    assert!(e.contains("batch_size") && e.contains("\"abc\""), "{e}");
    let e = err(None, &["model.fps_start=middle"]);
    assert!(e.contains("model.fps_start") && e.contains("`random` or `first`"), "{e}");
}

#[test]
fn impossible_values_say_what_is_allowed() {
    let e = err(None, &["num_point=100"]);
    assert!(e.contains("num_point = 100") && e.contains("4^nblocks = 16") && e.contains("96"), "{e}");
    let e = err(None, &["model.nblocks=3", "num_point=96"]);
    assert!(e.contains("4^nblocks = 64"), "{e}");
    assert!(err(None, &["model.dropout=1.5"]).contains("model.dropout"));
    assert!(err(None, &["device=gpu"]).contains("auto, cpu, cuda, cuda:N"));
    assert!(err(None, &["batch_size=0"]).contains("batch_size = 0"));
    assert!(err(None, &["model.ball_radius=-1"]).contains("model.ball_radius"));
    assert!(err(None, &["nonsense"]).contains("key=value"));
    assert!(err(None, &["distributed.timeout_s=0"]).contains("distributed.timeout_s = 0"));
    assert!(err(None, &["distributed.bucket_mb=-2"]).contains("distributed.bucket_mb"));
    let e = err(None, &["model.ego_motion=planar"]);
    assert!(e.contains("model.ego_motion = planar") && e.contains("model.eve_head = doppler_fit"), "{e}");
    assert!(err(None, &["model.ego_motion=sideways"]).contains("model.ego_motion"));
    let e = err(None, &["model.mos_static_weight=true"]);
    assert!(e.contains("model.mos_static_weight = true") && e.contains("model.eve_head = doppler_fit"), "{e}");
    let e = err(None, &["model.eve_head=doppler_fit", "model.mos_static_weight=true", "model.mos_velocity=raw"]);
    assert!(e.contains("model.mos_velocity = compensated"), "{e}");
}

#[test]
fn the_distributed_section_is_saved_only_where_it_differs_from_the_defaults() {
    // Run folders made before the section existed hold configs without it and must resume.
    assert!(!Config::default().to_yaml().contains("distributed"));
    let synced = Config::load(None, &["distributed.sync_batchnorm=true".to_string()]).unwrap();
    assert!(synced.to_yaml().contains("sync_batchnorm: true"));
}

#[test]
fn saving_never_replaces_a_different_file() {
    let cfg = Config::default();
    let p = std::env::temp_dir().join(format!("radarmoseve-cfg-save-{}.yaml", std::process::id()));
    let _ = std::fs::remove_file(&p);
    cfg.save(&p).unwrap();
    cfg.save(&p).unwrap(); // the same content is fine
    let mut other = cfg.clone();
    other.batch_size = 9;
    assert!(other.save(&p).is_err());
    assert_eq!(Config::load(Some(&p), &[]).unwrap(), cfg);
}

#[test]
fn neighbourhoods_larger_than_the_frame_are_refused_and_larger_than_a_level_noted() {
    let e = format!("{:#}", Config::load(None, &["model.nneighbor=600".into()]).unwrap_err());
    assert!(e.contains("model.nneighbor = 600") && e.contains("num_point = 512"), "{e}");
    assert!(
        Config::load(None, &[]).unwrap().notes().is_empty(),
        "the paper's model has 32 points at its coarsest level"
    );
    let tiny_file = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml"));
    assert!(Config::load(Some(tiny_file), &[]).unwrap().notes().is_empty(), "tiny.yaml is valid without a note");
    let notes = Config::load(Some(tiny_file), &["model.nneighbor=8".into()]).unwrap().notes();
    assert_eq!(notes.len(), 1, "{notes:?}");
    assert!(notes[0].contains("nneighbor = 8") && notes[0].contains("the 4 points of encoder level 2"), "{notes:?}");
}

/// The authors' Hydra files, in exactly their shape: `config/eve.yaml` and `config/mos.yaml`
/// with a `defaults` list naming `config/model/EVE.yaml` and `MOS.yaml`.
fn authors_configs(dir: &std::path::Path) -> std::path::PathBuf {
    let config = dir.join("config");
    std::fs::create_dir_all(config.join("model")).unwrap();
    for (task, name, head) in [("eve", "EVE", "output_dim: 1"), ("mos", "MOS", "num_class: 2")] {
        let text = format!(
            "defaults:\n  - model: {name}\n\nbatch_size: 4\nepoch: 1000\nlearning_rate: 1e-3\ngpu: 0\nnum_point: 512\n\
             optimizer: Adam\nweight_decay: 1e-3\nnormal: False\nlr_decay: 0.5\nstep_size: 10\n{head}\n\
             description: ''\ndata_path: /data/RadarMOSEVE\n\nhydra:\n  run:\n    dir: log/{task}/${{model.name}}\n\
             \x20 sweep:\n    dir: log/{task}\n    subdir: ${{model.name}}\n"
        );
        std::fs::write(config.join(format!("{task}.yaml")), text).unwrap();
        let model = format!("nneighbor: 16\nnblocks: 2\ntransformer_dim: 512\nname: {name}\n");
        std::fs::write(config.join("model").join(format!("{name}.yaml")), model).unwrap();
    }
    config
}

#[test]
fn the_authors_hydra_files_load_as_they_are_and_say_what_each_key_became() {
    let dir = std::env::temp_dir().join(format!("radarmoseve-test-hydra-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = authors_configs(&dir);
    for task in ["eve", "mos"] {
        let cfg = Config::load(Some(&config.join(format!("{task}.yaml"))), &["device=cpu".into()]).unwrap();
        assert_eq!((cfg.epoch, cfg.step_size, cfg.batch_size, cfg.num_point), (1000, 10, 4, 512));
        assert_eq!((cfg.learning_rate, cfg.weight_decay, cfg.lr_decay), (1e-3, 1e-3, 0.5));
        assert_eq!((cfg.model.nneighbor, cfg.model.nblocks, cfg.model.transformer_dim), (16, 2, 512));
        assert_eq!((cfg.data_path.as_str(), cfg.device.as_str()), ("/data/RadarMOSEVE", "cpu"));
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_radarmoseve"))
            .args(["config", "--config"])
            .arg(config.join(format!("{task}.yaml")))
            .output()
            .unwrap();
        let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "{stderr}");
        assert!(stdout.contains("device: cuda:0"), "gpu: 0 maps to the device:\n{stdout}");
        for said in ["gpu = 0", "normal = False", "hydra: ignored", "description", "model.name", "defaults: model:"] {
            assert!(stderr.contains(said), "no line for `{said}`:\n{stderr}");
        }
        let head = if task == "eve" { "output_dim = 1" } else { "num_class = 2" };
        assert!(stderr.contains(head), "{stderr}");
        // The file is named once, not on every line with its overrides; an explicit
        // device wins over the file's gpu, and the line says so.
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_radarmoseve"))
            .args(["config", "--config"])
            .arg(config.join(format!("{task}.yaml")))
            .args(["device=cpu", "batch_size=2"])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(stderr.matches(&format!("{task}.yaml")).count(), 1, "{stderr}");
        assert!(
            stderr.contains("gpu = 0 left aside: the device override wins") && !stderr.contains("batch_size=2"),
            "{stderr}"
        );
    }
    // What does not fit is refused, naming the key.
    let eve = config.join("eve.yaml");
    let text = std::fs::read_to_string(&eve).unwrap();
    std::fs::write(&eve, text.replace("output_dim: 1", "output_dim: 3")).unwrap();
    let e = format!("{:#}", Config::load(Some(&eve), &[]).unwrap_err());
    assert!(e.contains("output_dim") && e.contains("eve.yaml"), "{e}");
    std::fs::write(&eve, text.replace("normal: False", "normal: True")).unwrap();
    let e = format!("{:#}", Config::load(Some(&eve), &[]).unwrap_err());
    assert!(e.contains("`normal`") && e.contains("not supported"), "{e}");
    std::fs::remove_file(config.join("model/EVE.yaml")).unwrap();
    std::fs::write(&eve, &text).unwrap();
    let e = format!("{:#}", Config::load(Some(&eve), &[]).unwrap_err());
    assert!(e.contains("model: EVE") && e.contains("EVE.yaml"), "{e}");
}

/// `epoch=2` on a file whose stage sections set their own epochs means two epochs for
/// both stages, not a top-level value that nothing reads; a stage's own override wins.
#[test]
fn an_override_of_a_key_the_stages_shadow_reaches_the_stages() {
    let demo = configs().join("demo.yaml");
    let load = |o: &[&str]| Config::load(Some(&demo), &o.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
    let plain = load(&[]);
    assert_eq!((plain.stage(Task::Eve).epochs, plain.stage(Task::Mos).epochs), (10, 6), "the file's own");
    let two = load(&["epoch=2"]);
    assert_eq!((two.stage(Task::Eve).epochs, two.stage(Task::Mos).epochs), (2, 2));
    let mixed = load(&["eve.epoch=5", "epoch=2"]);
    assert_eq!((mixed.stage(Task::Eve).epochs, mixed.stage(Task::Mos).epochs), (5, 2));
    // The demo sets no stage batch size: the top-level one is the stages' already.
    let batch = load(&["batch_size=2"]);
    assert_eq!((batch.stage(Task::Eve).batch_size, batch.eve.batch_size), (2, None));
}

/// `bench`'s model groups build their inputs as the deployment does, so that every MOS
/// input the config allows runs: the Doppler-fit head's wider output, the evidence's and
/// the static weights' columns (once, `bench model.eve_head=doppler_fit` stopped with a
/// shape error in its inference row).
#[test]
fn bench_runs_its_model_groups_with_every_mos_input() {
    use radarmoseve::commands::bench::{run, BenchOptions, Group};
    let tiny = configs().join("tiny.yaml");
    let variants: [&[&str]; 3] = [
        &[],
        &["model.eve_head=doppler_fit"],
        &["model.eve_head=doppler_fit", "model.mos_evidence=true", "model.mos_static_weight=true"],
    ];
    for overrides in variants {
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        let cfg = Config::load(Some(&tiny), &o).unwrap();
        for only in [Group::Mos, Group::Inference, Group::Stream] {
            let opts = BenchOptions {
                runs: 1,
                device: tch::Device::Cpu,
                profile: None,
                max_points: 512,
                only: Some(only),
                cfg: cfg.clone(),
            };
            let rows = run(&opts);
            assert!(!rows.is_empty() && rows.iter().all(|r| r.median_s > 0.0), "{overrides:?} {only:?}");
        }
    }
}
