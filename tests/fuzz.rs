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
