//! Bounded property tests of everything a user hands the program: the readers (random and
//! mutated files), the generator's parameters, config overrides, the Hydra `defaults`
//! list and the study file. Every input gives a result or an error, never a panic, and
//! what is accepted holds the bounds the README's Safety section states. Each suite runs
//! in a child process limited to 2 GiB of memory (`common::run_memory_limited`), so an
//! input that would take more fails the suite. `FUZZ_CASES=N cargo test --release --test
//! fuzz -- --nocapture` runs a longer pass (the README gives the numbers of one).

mod common;

use radarmoseve::config::Config;
use radarmoseve::data::synth::{Difficulty, Preset, SynthParams, MAX_POINTS_PER_FRAME, MAX_SYNTH_POINTS};
use radarmoseve::rng::Rng;
use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::time::Duration;

/// How long one suite may run before it fails as a hang.
const SUITE_LIMIT: Duration = Duration::from_secs(900);

fn cases() -> usize {
    std::env::var("FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(500)
}

/// A copy of `valid` with a few bytes flipped, inserted, removed or the tail cut off.
fn mutate(valid: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut b = valid.to_vec();
    for _ in 0..1 + rng.below(4) {
        match rng.below(4) {
            0 if !b.is_empty() => {
                let i = rng.below(b.len());
                b[i] = rng.next_u64() as u8;
            }
            1 => {
                let i = rng.below(b.len() + 1);
                b.insert(i, rng.next_u64() as u8);
            }
            2 if !b.is_empty() => {
                b.remove(rng.below(b.len()));
            }
            _ => b.truncate(rng.below(b.len() + 1)),
        }
    }
    b
}

fn random_bytes(rng: &mut Rng) -> Vec<u8> {
    (0..rng.below(300)).map(|_| rng.next_u64() as u8).collect()
}

/// Feeds `n` inputs through `read` (written to `path` first); returns how many ran, and
/// fails on the first panic with the input that caused it.
fn fuzz(name: &str, path: &Path, valid: &[u8], seed: u64, read: &dyn Fn(&Path)) -> usize {
    let mut rng = Rng::new(seed);
    let n = cases();
    for i in 0..n {
        let input = if i % 4 == 0 { random_bytes(&mut rng) } else { mutate(valid, &mut rng) };
        std::fs::write(path, &input).unwrap();
        if catch_unwind(AssertUnwindSafe(|| read(path))).is_err() {
            let kept = path.with_extension("panic");
            std::fs::copy(path, &kept).unwrap();
            panic!("{name}: input {i} panicked; kept as {}", kept.display());
        }
    }
    eprintln!("{name}: {n} inputs, no panic");
    n
}

#[test]
fn readers_never_panic_on_random_or_mutated_input() {
    suite("readers_worker");
}

#[test]
fn generator_overrides_hydra_defaults_and_study_files_never_panic_and_stay_bounded() {
    suite("inputs_worker");
}

#[test]
fn mutated_bags_never_abort_or_panic_and_every_error_names_the_file() {
    suite("bags_worker");
}

/// Runs a worker under the memory limit and says what it used.
fn suite(worker: &str) {
    let (text, peak) = common::run_memory_limited(worker, SUITE_LIMIT);
    let summary: Vec<&str> = text.lines().filter(|l| l.contains("no panic")).collect();
    assert!(!summary.is_empty(), "{worker} said nothing of its inputs:\n{text}");
    eprintln!(
        "{}\n{worker}: peak resident memory {:.0} MiB under a {} MiB limit",
        summary.join("\n"),
        peak as f64 / (1 << 20) as f64,
        common::FUZZ_MEMORY_LIMIT >> 20
    );
}

#[test]
#[ignore = "the readers' suite, which its parent test runs under the memory limit"]
fn readers_worker() {
    common::assert_memory_limited();
    let dir = common::tmpdir("fuzz");
    let mut total = 0;

    let points = b"1.0 2.0 0.1 -3.5 0\n-4.2 10.0 0.3 1.5 252\n0.5 30.0 -0.2 -8.0 1\n";
    total += fuzz("RadarMOSEVE points", &dir.join("p.xyz"), points, 1, &|p| {
        let text = String::from_utf8_lossy(&std::fs::read(p).unwrap()).into_owned();
        let _ = radarmoseve::data::moseve::parse_points(&text, p, true);
    });

    let record: Vec<u8> = (0..14).flat_map(|i| (i as f32 * 0.7).to_le_bytes()).collect();
    let vod: Vec<u8> = record.iter().copied().cycle().take(7 * 4 * 6).collect();
    total += fuzz("View-of-Delft binary", &dir.join("v.bin"), &vod, 2, &|p| {
        let _ = radarmoseve::data::vod::read_frame(p, &Default::default());
    });
    let tj: Vec<u8> = record.iter().copied().cycle().take(8 * 4 * 6).collect();
    total += fuzz("TJ4DRadSet binary", &dir.join("t.bin"), &tj, 3, &|p| {
        let _ = radarmoseve::data::tj4d::read_frame(p);
    });

    let mut pcd = b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z vx vy vx_comp vy_comp\nSIZE 4 4 4 4 4 4 4\nTYPE F F F F F F F\nCOUNT 1 1 1 1 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA binary\n".to_vec();
    pcd.extend((0..14).flat_map(|i| (i as f32 - 5.0).to_le_bytes()));
    total += fuzz("nuScenes PCD", &dir.join("n.pcd"), &pcd, 4, &|p| {
        let _ = radarmoseve::data::nuscenes::read_sweep(p, 0);
    });

    let yaml = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/demo.yaml")).unwrap();
    total += fuzz("YAML config", &dir.join("c.yaml"), &yaml, 5, &|p| {
        let _ = radarmoseve::config::Config::load(Some(p), &[]);
    });

    let cfg =
        radarmoseve::config::Config::load(None, &["model.transformer_dim=8".into(), "num_point=16".into()]).unwrap();
    let model = radarmoseve::model::Model::new(radarmoseve::task::Task::Eve, &cfg.net(), tch::Device::Cpu);
    let st = dir.join("w.safetensors");
    radarmoseve::weights::save(&model.vs, &st).unwrap();
    let valid = std::fs::read(&st).unwrap();
    total += fuzz("safetensors", &dir.join("m.safetensors"), &valid, 6, &|p| {
        let _ = radarmoseve::weights::load(&model.vs, p);
    });
    eprintln!("fuzz: {total} inputs in all, no panic");
}

/// Runs `check` on input `i` (described by `what`), failing on a panic with the input.
fn guarded(name: &str, i: usize, what: &dyn std::fmt::Debug, check: impl FnOnce()) {
    if catch_unwind(AssertUnwindSafe(check)).is_err() {
        panic!("{name}: input {i} panicked: {what:?}");
    }
}

/// Values a careless or hostile user types: out of range, not finite, of the wrong type.
const VALUES: [&str; 30] = [
    "0",
    "-0",
    "-1",
    "1",
    "0.5",
    "2",
    "3",
    "7",
    "64",
    "1e308",
    "-1e308",
    ".inf",
    "-.inf",
    ".nan",
    "1e-300",
    "4294967296",
    "18446744073709551616",
    "-5",
    "100001",
    "50000001",
    "1e12",
    "2147483648",
    "1099511627776",
    "[1, 2]",
    "[100, 1]",
    "true",
    "null",
    "x",
    "{}",
    "\"\"",
];

fn pick<'a>(rng: &mut Rng, from: &[&'a str]) -> &'a str {
    from[rng.below(from.len())]
}

/// Values that are fine and values that are not, two of three drawn from the fine ones,
/// so that inputs of several parts are accepted often enough to exercise both paths.
struct Pool<'a> {
    good: &'a [&'a str],
    bad: &'a [&'a str],
}

impl<'a> Pool<'a> {
    fn draw(&self, rng: &mut Rng) -> &'a str {
        let from = if rng.below(3) < 2 { self.good } else { self.bad };
        pick(rng, from)
    }
}

#[test]
#[ignore = "the generator, override, Hydra and study suite, which its parent test runs under the memory limit"]
fn inputs_worker() {
    common::assert_memory_limited();
    let dir = common::tmpdir("fuzz-inputs");
    let n = cases();
    let (accepted, generated) = generator_parameters(n / 2, 11);
    eprintln!("generator parameters: {} inputs ({accepted} accepted, {generated} generated), no panic", n / 2);
    let accepted = config_overrides(n, 12);
    eprintln!("config overrides: {n} inputs ({accepted} accepted), no panic");
    let accepted = hydra_defaults(&dir, n, 13);
    eprintln!("Hydra defaults: {n} inputs ({accepted} accepted), no panic");
    let accepted = study_files(&dir, n, 14);
    eprintln!("study files: {n} structured inputs ({accepted} accepted), no panic");
    let study = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/studies/tiny.yaml")).unwrap();
    fuzz("study file bytes", &dir.join("s.yaml"), &study, 15, &|p| {
        let _ = radarmoseve::commands::study::read(p);
    });
}

/// `synth --set` pairs drawn from every parameter and [`VALUES`]: refused, or a sequence
/// within the stated bounds; the accepted ones of at most 30 frames are generated and
/// checked. Returns how many were accepted and generated.
fn generator_parameters(n: usize, seed: u64) -> (usize, usize) {
    let mut rng = Rng::new(seed);
    let defaults = serde_yaml::to_value(SynthParams::new(Preset::Road, Difficulty::Hard, 10, 1)).unwrap();
    let keys: Vec<(String, Option<f64>)> = defaults
        .as_mapping()
        .unwrap()
        .iter()
        .filter_map(|(k, v)| Some((k.as_str()?.to_string(), v.as_f64())))
        .collect();
    let frames = [0u32, 1, 2, 5, 13, 30, 60_000, 100_000_000, u32::MAX];
    let (mut accepted, mut generated) = (0, 0);
    for i in 0..n {
        let preset = if rng.below(2) == 0 { Preset::Road } else { Preset::Water };
        let difficulty = if rng.below(2) == 0 { Difficulty::Standard } else { Difficulty::Hard };
        let f = frames[rng.below(frames.len())];
        // Half the values are hostile; half scale a numeric default, mostly within range,
        // so that many sequences are accepted and generated.
        let pairs: Vec<String> = (0..1 + rng.below(4))
            .map(|_| {
                let (key, default) = &keys[rng.below(keys.len())];
                match default {
                    Some(d) if rng.below(2) == 0 => format!("{key}={}", d * [0.0, 0.25, 1.0, 3.0][rng.below(4)]),
                    _ => format!("{key}={}", pick(&mut rng, &VALUES)),
                }
            })
            .collect();
        guarded("generator parameters", i, &(f, &pairs), || {
            let Ok(p) = SynthParams::new(preset, difficulty, f, i as u64).with_overrides(&pairs) else { return };
            accepted += 1;
            assert!(p.frames >= 1 && p.max_points <= MAX_POINTS_PER_FRAME, "accepted {pairs:?}");
            assert!(p.frames as u64 * p.max_points as u64 <= MAX_SYNTH_POINTS, "accepted {pairs:?}");
            if p.frames > 30 {
                return;
            }
            let s = radarmoseve::data::synth::generate(&p);
            assert_eq!(s.frames.len(), p.frames as usize);
            for fr in &s.frames {
                assert!(fr.points.len() <= p.max_points, "{pairs:?}: {} points", fr.points.len());
                assert!(fr.points.iter().flatten().all(|v| v.is_finite()), "{pairs:?}: a value not finite");
                assert!(fr.labels.as_ref().is_none_or(|l| l.len() == fr.points.len()), "{pairs:?}: labels");
            }
            generated += 1;
        });
    }
    (accepted, generated)
}

/// One to four `key=value` overrides over every config key: refused, or a config within
/// the size bounds.
fn config_overrides(n: usize, seed: u64) -> usize {
    let mut rng = Rng::new(seed);
    let mut accepted = 0;
    let keys: Vec<String> = Config::load(None, &[]).unwrap().leaves().into_keys().collect();
    for i in 0..n {
        let pairs: Vec<String> = (0..1 + rng.below(4))
            .map(|_| format!("{}={}", keys[rng.below(keys.len())], pick(&mut rng, &VALUES)))
            .collect();
        guarded("config overrides", i, &pairs, || {
            let Ok(c) = Config::load(None, &pairs) else { return };
            accepted += 1;
            assert!((1..=1 << 20).contains(&c.num_point), "{pairs:?}: num_point {}", c.num_point);
            assert!(c.num_threads <= 1024 && c.model.nneighbor <= 1024, "{pairs:?}");
            assert!(c.model.transformer_dim <= 8192, "{pairs:?}");
            assert!(c.data.frame_rate_hz.is_finite() && c.data.frame_rate_hz > 0.0, "{pairs:?}");
            let _ = (c.net(), c.runtime());
        });
    }
    accepted
}

/// Authors'-Hydra files whose `defaults` entries are drawn from names, paths, links and
/// malformed items: refused, or composed from the config folder's own option files only.
/// A file outside holds a key and a value found nowhere inside; neither may reach a
/// loaded config or an error message.
fn hydra_defaults(dir: &Path, n: usize, seed: u64) -> usize {
    let conf = dir.join("hydra/config");
    std::fs::create_dir_all(conf.join("model/sub")).unwrap();
    std::fs::write(dir.join("hydra/evil.yaml"), "nneighbor: 3\nsecret_outside_key: 1\n").unwrap();
    std::fs::create_dir_all(dir.join("hydra/outside/model")).unwrap();
    std::fs::write(dir.join("hydra/outside/model/EVE.yaml"), "nneighbor: 3\nsecret_outside_key: 1\n").unwrap();
    std::fs::write(conf.join("model/EVE.yaml"), "nneighbor: 8\n").unwrap();
    std::fs::write(conf.join("model/MOS.yaml"), "nneighbor: 12\n").unwrap();
    std::fs::write(conf.join("model/sub/X.yaml"), "nneighbor: 16\n").unwrap();
    std::os::unix::fs::symlink(dir.join("hydra/evil.yaml"), conf.join("model/linked.yaml")).unwrap();
    std::os::unix::fs::symlink(dir.join("hydra/outside/model"), conf.join("model/dir")).unwrap();
    std::os::unix::fs::symlink(conf.join("model/EVE.yaml"), conf.join("model/inner.yaml")).unwrap();
    let outside = dir.join("hydra/evil").display().to_string();
    let names = Pool {
        good: &["EVE", "MOS", "inner", "sub/X", "_self_"],
        bad: &[
            "linked",
            "dir/EVE",
            "../evil",
            "../../evil",
            "../../../evil",
            &outside,
            "evil",
            "EVE.yaml",
            "./EVE",
            ".",
            "..",
            "",
            " ",
            "~",
            "$HOME",
            "model/../EVE",
            "EVE/..",
            "nope",
            "null",
            "1",
            "[EVE]",
            "{a: b}",
        ],
    };
    let groups = Pool { good: &["model"], bad: &["../model", "hydra", "", "..", "model/sub", "MODEL", "1"] };
    let mut rng = Rng::new(seed);
    let file = conf.join("eve.yaml");
    let mut accepted = 0;
    for i in 0..n {
        let entries: Vec<String> = (0..rng.below(4))
            .map(|_| match rng.below(6) {
                0 => format!("  - {}", names.draw(&mut rng)),
                1 => format!("  - {}: {}", groups.draw(&mut rng), names.draw(&mut rng)),
                2 => format!("  - {}: [{}]", groups.draw(&mut rng), names.draw(&mut rng)),
                _ => format!("  - model: {}", names.draw(&mut rng)),
            })
            .collect();
        let body = if entries.is_empty() && rng.below(2) == 0 {
            format!("defaults: {}\nnum_point: 128\n", pick(&mut rng, &VALUES))
        } else {
            format!("defaults:\n{}\nnum_point: 128\n", entries.join("\n"))
        };
        std::fs::write(&file, &body).unwrap();
        guarded("Hydra defaults", i, &body, || match Config::load(Some(&file), &[]) {
            Ok(c) => {
                accepted += 1;
                let inside = [8, 12, 16, Config::default().model.nneighbor];
                assert!(inside.contains(&c.model.nneighbor), "{body}\nread a file outside the config folder");
            }
            Err(e) => {
                let e = format!("{e:#}");
                assert!(!e.contains("secret_outside_key"), "{body}\nan error shows a key of a file outside: {e}");
            }
        });
    }
    accepted
}

/// Study files assembled from good and bad names, configs, seeds and variants: refused
/// before any run, or a study whose runs are distinct folders beside its own files.
fn study_files(dir: &Path, n: usize, seed: u64) -> usize {
    let names = Pool {
        good: &["s", "tiny-study"],
        bad: &["", ".", "..", "a/b", "/abs", "results.json", "results.md", "results.png", "x\\y", "null"],
    };
    let configs =
        Pool { good: &["../../configs/tiny.yaml"], bad: &["missing.yaml", "/etc/passwd", "", "..", "null", "[a]"] };
    let seeds = Pool {
        good: &["[1, 2]", "[-1, 0]", "[9223372036854775807, -9223372036854775808]"],
        bad: &["[1, 1]", "[]", "[1, x]", "1", "null", "[1.5]"],
    };
    let variant_names = Pool {
        good: &["full", "b", "no-cross-attention"],
        bad: &["results.json", "results.md", "results.png", "..", "a/b", "", "full"],
    };
    let overrides = Pool {
        good: &["[]", "[seed=1]", "[model.cross_attention=false]"],
        bad: &["[num_point=0]", "[nope=1]", "x", "null"],
    };
    let mut rng = Rng::new(seed);
    let folder = dir.join("studies/sub");
    std::fs::create_dir_all(&folder).unwrap();
    let file = folder.join("study.yaml");
    let mut accepted = 0;
    for i in 0..n {
        let mut text = String::new();
        for (key, value) in [
            ("name", names.draw(&mut rng)),
            ("config", configs.draw(&mut rng)),
            ("seeds", seeds.draw(&mut rng)),
            ("overrides", overrides.draw(&mut rng)),
        ] {
            if rng.below(8) != 0 {
                text += &format!("{key}: {value}\n");
            }
        }
        if rng.below(8) != 0 {
            text += "variants:\n";
            for _ in 0..rng.below(4) {
                text += &format!("  - name: {}\n", variant_names.draw(&mut rng));
                if rng.below(2) == 0 {
                    text += &format!("    overrides: {}\n", overrides.draw(&mut rng));
                }
            }
        }
        if rng.below(10) == 0 {
            text += "unknown_key: 1\n";
        }
        std::fs::write(&file, &text).unwrap();
        guarded("study files", i, &text, || {
            let Ok(s) = radarmoseve::commands::study::read(&file) else { return };
            accepted += 1;
            let mut seen = std::collections::BTreeSet::new();
            assert!(!s.seeds.is_empty() && s.seeds.iter().all(|x| seen.insert(*x)), "{text}\nseeds {:?}", s.seeds);
            let mut names = std::collections::BTreeSet::new();
            for v in &s.variants {
                assert!(names.insert(v.name.clone()), "{text}\nvariant {} twice", v.name);
                assert!(!["results.json", "results.md", "results.png"].contains(&v.name.as_str()), "{text}");
                assert!(radarmoseve::fsutil::ensure_folder_name(&v.name).is_ok(), "{text}");
            }
            assert!(radarmoseve::fsutil::ensure_folder_name(&s.name).is_ok() && !s.variants.is_empty(), "{text}");
            // A relative config is the study file's neighbour, whatever the working folder.
            let given = text.lines().find_map(|l| l.strip_prefix("config: ")).unwrap_or_default();
            assert!(
                Path::new(given).is_absolute() || s.config.starts_with(&folder),
                "{text}\nconfig {}",
                s.config.display()
            );
        });
    }
    accepted
}

/// A valid ROS 2 bag of `frames` radar clouds (x, y, z, v_r, rcs) with a twist each, in
/// chunks of about 2 KiB (so several), each compressed with `compression`.
fn valid_bag(compression: mcap::Compression, frames: usize, rng: &mut Rng) -> Vec<u8> {
    use radarmoseve::data::bag::msgs::{self, Datatype, Header, PointCloud2, PointField, Twist};
    let mut out = std::io::Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(Some(compression))
        .chunk_size(Some(2048))
        .create(&mut out)
        .unwrap();
    let cloud_schema =
        w.add_schema(radarmoseve::data::bag::POINTCLOUD2, "ros2msg", &msgs::pointcloud2_schema()).unwrap();
    let twist_type = msgs::TWIST_TYPES[2];
    let twist_schema = w.add_schema(twist_type, "ros2msg", &msgs::twist_with_covariance_stamped_schema()).unwrap();
    let cloud = w.add_channel(cloud_schema, "/radar/points", "cdr", &Default::default()).unwrap();
    let twist = w.add_channel(twist_schema, "/odom", "cdr", &Default::default()).unwrap();
    let names = ["x", "y", "z", "v_r", "rcs"];
    let fields: Vec<PointField> = names
        .iter()
        .enumerate()
        .map(|(i, n)| PointField { name: (*n).into(), offset: 4 * i as u32, datatype: Datatype::F32, count: 1 })
        .collect();
    for f in 0..frames {
        let stamp_ns = 1_700_000_000_000_000_000 + f as i64 * 100_000_000;
        let header = Header { stamp_ns, frame_id: "radar".into() };
        let points = 16 + rng.below(16);
        let data: Vec<u8> =
            (0..points * names.len()).flat_map(|_| (rng.uniform(-20.0, 40.0) as f32).to_le_bytes()).collect();
        let step = 4 * names.len() as u32;
        let c = PointCloud2 {
            header: header.clone(),
            height: 1,
            width: points as u32,
            fields: fields.clone(),
            is_bigendian: false,
            point_step: step,
            row_step: step * points as u32,
            data,
            is_dense: true,
        };
        let t = Twist { header, linear: [5.0 + f as f64 * 0.1, 0.0, 0.0], angular: [0.0; 3] };
        for (channel_id, bytes) in [(cloud, c.encode()), (twist, t.encode_with_covariance(&[0.01; 36]))] {
            let time = stamp_ns as u64;
            let h = mcap::records::MessageHeader { channel_id, sequence: f as u32, log_time: time, publish_time: time };
            w.write_to_known_channel(&h, &bytes).unwrap();
        }
    }
    w.finish().unwrap();
    drop(w);
    out.into_inner()
}

/// Where the top-level records of a bag are: (offset of the opcode, opcode, body length).
fn records(bag: &[u8]) -> Vec<(usize, u8, u64)> {
    let mut at = 8;
    let mut out = Vec::new();
    while at + 9 <= bag.len() {
        let len = u64::from_le_bytes(bag[at + 1..at + 9].try_into().unwrap());
        out.push((at, bag[at], len));
        at += 9 + len as usize;
    }
    out
}

/// Lengths a hostile writer puts in a length field: enormous, just past the data, or off by one.
fn hostile_length(rng: &mut Rng, honest: u64, file: usize) -> u64 {
    match rng.below(6) {
        0 => u64::MAX - rng.below(16) as u64,
        1 => 17_961_439_000_043_280,
        2 => 1 << (32 + rng.below(31)),
        3 => file as u64 * (2 + rng.below(1000) as u64),
        4 => honest.wrapping_add(1 + rng.below(64) as u64),
        _ => honest.saturating_sub(1 + rng.below(64) as u64),
    }
}

/// A copy of `valid` mutated as a corrupt disk or a hostile writer would: cut short, bytes
/// flipped, a record's length, a chunk's unpacked size, compressed size, CRC or codec name
/// overwritten, or a record's opcode changed.
fn mutate_bag(valid: &[u8], rng: &mut Rng) -> (Vec<u8>, &'static str) {
    let recs = records(valid);
    let mut b = valid.to_vec();
    let (at, op, len) = recs[rng.below(recs.len())];
    let chunks: Vec<&(usize, u8, u64)> = recs.iter().filter(|r| r.1 == 0x06).collect();
    let &(chunk, _, chunk_len) = chunks[rng.below(chunks.len())];
    let put8 = |b: &mut Vec<u8>, i: usize, v: u64| b[i..i + 8].copy_from_slice(&v.to_le_bytes());
    let body = chunk + 9;
    let what = match rng.below(8) {
        0 => {
            b.truncate(rng.below(valid.len()));
            "truncated"
        }
        1 => {
            b = mutate(valid, rng);
            "bytes flipped, inserted or removed"
        }
        2 => {
            put8(&mut b, at + 1, hostile_length(rng, len, valid.len()));
            "a record length"
        }
        3 => {
            let honest = u64::from_le_bytes(b[body + 16..body + 24].try_into().unwrap());
            put8(&mut b, body + 16, hostile_length(rng, honest, valid.len()));
            "a chunk's unpacked size"
        }
        4 => {
            let name = u32::from_le_bytes(b[body + 28..body + 32].try_into().unwrap()) as usize;
            let at = body + 32 + name;
            let honest = u64::from_le_bytes(b[at..at + 8].try_into().unwrap());
            put8(&mut b, at, hostile_length(rng, honest, chunk_len as usize));
            "a chunk's compressed size"
        }
        5 => {
            let crc = body + 24 + 4 * rng.below(2);
            b[crc..crc + 4].copy_from_slice(&(rng.next_u64() as u32).to_le_bytes());
            "a chunk's CRC or codec name length"
        }
        6 => {
            // Inside the chunk's records: a flipped byte of the packed data.
            let i = body + 40 + rng.below((chunk_len as usize).saturating_sub(40).max(1));
            let i = i.min(b.len() - 1);
            b[i] ^= 1 << rng.below(8);
            "a chunk's packed bytes"
        }
        _ => {
            b[at] = if rng.below(2) == 0 { rng.next_u64() as u8 } else { op ^ (1 << rng.below(4)) };
            "a record's opcode"
        }
    };
    (b, what)
}

#[test]
#[ignore = "the bags' suite, which its parent test runs under the memory limit"]
fn bags_worker() {
    use radarmoseve::data::source::{self, ReadOptions, SourceFormat};
    common::assert_memory_limited();
    let dir = common::tmpdir("fuzz-bags");
    let mut rng = Rng::new(7);
    let valid = [valid_bag(mcap::Compression::Zstd, 40, &mut rng), valid_bag(mcap::Compression::Lz4, 40, &mut rng)];
    let path = dir.join("b.mcap");
    for v in &valid {
        std::fs::write(&path, v).unwrap();
        let rec = source::read(SourceFormat::Mcap, &path, &ReadOptions::default()).expect("the valid bag reads");
        assert_eq!(rec.frames.len(), 40, "the valid bag's frames");
        assert!(records(v).iter().filter(|r| r.1 == 0x06).count() >= 4, "the valid bag has several chunks");
    }
    let n = 2 * cases();
    let (mut read, mut refused) = (0, BTreeMap::<&str, usize>::new());
    for i in 0..n {
        let (bytes, what) = mutate_bag(&valid[i % 2], &mut rng);
        std::fs::write(&path, &bytes).unwrap();
        let mut errors = Vec::new();
        guarded("bag", i, &what, || {
            if let Err(e) = radarmoseve::data::bag::inspect(&path) {
                errors.push(format!("data inspect: {e:#}"));
            }
            // `convert --from mcap` and `infer --format mcap` read through this.
            match source::read(SourceFormat::Mcap, &path, &ReadOptions::default()) {
                Ok(_) => read += 1,
                Err(e) => errors.push(format!("read: {e:#}")),
            }
        });
        for e in &errors {
            let kept = dir.join(format!("unnamed-{i}.mcap"));
            if !e.contains(path.to_str().unwrap()) {
                std::fs::copy(&path, &kept).unwrap();
                panic!("bag {i} ({what}): an error that does not name the file (kept as {}): {e}", kept.display());
            }
        }
        if !errors.is_empty() {
            *refused.entry(what).or_default() += 1;
        }
    }
    eprintln!("bags: {n} mutated bags (zstd and lz4, several chunks each), {read} read, refused with the file named: {refused:?}, no panic");
}
