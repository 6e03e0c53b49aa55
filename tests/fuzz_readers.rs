//! A bounded property test of every reader: random and mutated inputs must give a result
//! or an error, never a panic. `FUZZ_CASES=N cargo test --release --test fuzz_readers`
//! runs a longer pass (the README gives the numbers of one).

mod common;

use radarmoseve::rng::Rng;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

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
