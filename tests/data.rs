//! Readers on real bytes (`../shared/data/real`), the synthetic generator's physics, the
//! sampling pipeline, and the errors for bad input.

mod common;

use radarmoseve::data::categories::Category;
use radarmoseve::data::loader::{batches, EpochPlan, Shard};
use radarmoseve::data::sampling::SampleSpec;
use radarmoseve::data::synth::{generate, Difficulty, Preset, SynthParams};
use radarmoseve::data::{moseve, nuscenes, pairs, tj4d, vod, LabelKind, Split};
use radarmoseve::egomotion::ransac_ego_velocity;
use radarmoseve::egomotion::{compensate, to_xy_plane, Doppler};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tch::Tensor;

fn err_text<T: std::fmt::Debug>(r: anyhow::Result<T>) -> String {
    format!("{:#}", r.expect_err("should fail"))
}

#[test]
fn vod_frames_give_the_speed_their_own_compensation_implies() {
    let Some(real) = common::shared_dir("data/real") else {
        return;
    };
    let frames = vod::read(&real.join("vod_example"), &vod::VodOptions::default()).unwrap();
    assert_eq!(frames.iter().map(|f| f.frame.number).collect::<Vec<_>>(), vec![549, 1047, 1201]);
    let raw = std::fs::read(real.join("vod_example/radar/training/velodyne/00549.bin")).unwrap();
    // Records of x, y, z, RCS, v_r, v_r_compensated, time.
    let records: Vec<Vec<f32>> = raw
        .chunks_exact(28)
        .map(|r| r.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect())
        .collect();
    let first = &records[0];
    // The frame's forward speed explains the file's own compensation, point by point
    // (v_r − v_r_comp = −v_ego · û, VoD's x forward), recomputed here from the bytes.
    let f = &frames[0];
    let speed = f64::from(f.frame.ego_speed.unwrap());
    let mut residuals: Vec<f64> = records
        .iter()
        .map(|r| {
            let u = [r[0], r[1], r[2]].map(f64::from);
            let norm = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
            let along = speed * u[0] + f.ego_velocity[1] * u[1] + f.ego_velocity[2] * u[2];
            (f64::from(r[4] - r[5]) + along / norm).abs()
        })
        .collect();
    residuals.sort_by(f64::total_cmp);
    assert!(
        residuals[residuals.len() / 2] < 0.01,
        "median residual {} at speed {speed}",
        residuals[residuals.len() / 2]
    );
    for f in &frames {
        // The relation v_r − v_r_comp = −v_ego · û holds to the millimetre per second.
        assert!(f.fit_residual < 0.01, "frame {}: median residual {}", f.frame.number, f.fit_residual);
        assert!(f.ego_velocity[0] > 1.0 && f.ego_velocity[0] < 4.0, "{:?}", f.ego_velocity);
        assert_eq!(f.labels, LabelKind::Pseudo);
        let labels = f.frame.labels.as_ref().unwrap();
        assert!(labels.contains(&0) && labels.len() == f.frame.points.len());
        // RANSAC on the raw Doppler agrees with the speed the compensation implies.
        let fit = ransac_ego_velocity(&Doppler::Radial.xy_plane_points(&f.frame.points), 0.2, 300, 1).unwrap();
        let e = (fit.forward_speed() - f.ego_velocity[0]).abs();
        assert!(e < 0.1, "frame {}: RANSAC {} vs implied {}", f.frame.number, fit.forward_speed(), f.ego_velocity[0]);
    }
    // Axes: VoD x forward, y left → x right, y forward.
    let p = frames[0].frame.points[0];
    assert_eq!((p[0], p[1], p[2], p[3]), (-first[1], first[0], first[2], first[4]));
}

#[test]
fn tj4d_frames_read_and_ransac_speed_is_consistent() {
    let Some(real) = common::shared_dir("data/real") else {
        return;
    };
    let frames = tj4d::read(&real.join("tj4d_sample")).unwrap();
    assert_eq!(frames.len(), 41);
    assert_eq!((frames[0].number, frames[40].number), (70070, 70110));
    let speeds: Vec<f64> = frames
        .iter()
        .map(|f| {
            assert!((2000..4000).contains(&f.points.len()) && f.labels.is_none() && f.ego_speed.is_none());
            ransac_ego_velocity(&Doppler::Radial.xy_plane_points(&f.points), 0.25, 300, 7).unwrap().forward_speed()
        })
        .collect();
    for w in speeds.windows(2) {
        assert!((w[1] - w[0]).abs() < 0.5, "RANSAC speed jumps between consecutive frames: {speeds:?}");
    }
    assert!(speeds.iter().all(|s| *s > 0.5), "the car drives forward: {speeds:?}");
}

#[test]
fn nuscenes_sweeps_read_points_records_and_imply_ego_velocity() {
    let Some(real) = common::shared_dir("data/real") else {
        return;
    };
    let sweeps = nuscenes::read(&real.join("nuscenes_radar"), None, None).unwrap();
    assert_eq!(sweeps.len(), 2);
    for s in &sweeps {
        assert_eq!(s.frame.points.len(), 125, "{}: POINTS records only, no padding", s.file);
        assert!(s.frame.points.iter().all(|p| p[2] == 0.0 && p.iter().all(|v| v.is_finite())));
        assert!(s.ego_velocity.is_some());
    }
}

/// Both shared sweeps come from rear radars (RADAR_BACK_LEFT, RADAR_BACK_RIGHT), which see
/// the ego motion backwards: in the sensor's axes the forward speed is negative. Turned by
/// the mounting, given as a yaw or through nuScenes' own tables, it is the vehicle's
/// forward speed, positive, and the points turn with it: a RANSAC fit to the turned points
/// agrees with the turned speed.
#[test]
fn a_rear_radar_turned_by_its_mounting_gives_a_positive_forward_speed() {
    let Some(real) = common::shared_dir("data/real") else {
        return;
    };
    let src = real.join("nuscenes_radar");
    let raw = nuscenes::read(&src, None, None).unwrap();
    assert!(raw.iter().all(|s| s.frame.ego_speed.unwrap() < -5.0), "a rear radar's own forward axis points backwards");
    let tables = common::tmpdir("nuscenes-tables");
    // nuScenes' layout: sample_data names each file's calibrated_sensor; rotation is w, x, y, z.
    let records: Vec<serde_json::Value> = raw
        .iter()
        .enumerate()
        .map(|(i, s)| serde_json::json!({"token": format!("sd{i}"), "calibrated_sensor_token": format!("cs{i}"), "filename": format!("sweeps/RADAR/{}", s.file)}))
        .collect();
    std::fs::write(tables.join("sample_data.json"), serde_json::to_string(&records).unwrap()).unwrap();
    let sensors: Vec<serde_json::Value> = (0..raw.len())
        .map(|i| serde_json::json!({"token": format!("cs{i}"), "translation": [-0.5, 0.6, 0.5], "rotation": [0.0, 0.0, 0.0, 1.0]}))
        .collect();
    std::fs::write(tables.join("calibrated_sensor.json"), serde_json::to_string(&sensors).unwrap()).unwrap();
    let by_yaw = nuscenes::read(&src, None, Some(180.0)).unwrap();
    let by_tables = nuscenes::read(&src, Some(&tables), None).unwrap();
    let ransac = radarmoseve::config::Config::default().baselines.full_frame_ransac();
    for ((r, y), t) in raw.iter().zip(&by_yaw).zip(&by_tables) {
        let (before, after) = (r.frame.ego_speed.unwrap(), y.frame.ego_speed.unwrap());
        assert!((after + before).abs() < 1e-4 && after > 5.0, "{}: {before} turned to {after}", r.file);
        assert_eq!(t.frame.ego_speed, y.frame.ego_speed, "{}: the tables' yaw is 180°", r.file);
        assert!(t
            .frame
            .points
            .iter()
            .zip(&y.frame.points)
            .all(|(a, b)| a.iter().zip(b).all(|(p, q)| (p - q).abs() < 1e-4)));
        let fit =
            radarmoseve::egomotion::ransac_adaptive(&Doppler::Radial.xy_plane_points(&y.frame.points), &ransac, 1)
                .unwrap()
                .forward_speed();
        assert!((fit as f32 - after).abs() < 0.3, "{}: RANSAC on the turned points {fit} vs {after}", r.file);
    }
    let err = nuscenes::read(&src, Some(&common::tmpdir("no-tables")), None).unwrap_err();
    assert!(format!("{err:#}").contains("calibrated_sensor.json: No such file"), "{err:#}");
    std::fs::write(tables.join("sample_data.json"), serde_json::to_string(&records[..1]).unwrap()).unwrap();
    let err = format!("{:#}", nuscenes::read(&src, Some(&tables), None).unwrap_err());
    assert!(
        err.contains(&format!("no sample_data record with a calibrated sensor for {}", raw[1].file))
            && err.contains("--mount-yaw"),
        "{err}"
    );
}

#[test]
fn an_unreadable_pcd_header_is_named() {
    let bad = common::tmpdir("pcd").join("bad.pcd");
    std::fs::write(&bad, b"# .PCD v0.7\nFIELDS x y\nSIZE 4 4\n").unwrap();
    assert!(err_text(nuscenes::read_sweep(&bad, 0)).contains("unreadable PCD header"));
}

#[test]
fn synthetic_sequences_are_deterministic_and_physical() {
    let params = SynthParams::new(Preset::Road, Difficulty::Standard, 300, 11);
    let data = generate(&params);
    let dir = common::tmpdir("synth");
    data.write(&dir.join("a")).unwrap();
    generate(&params).write(&dir.join("b")).unwrap();
    let (frames, splits) = (&data.frames, &data.splits);
    for name in ["points/000123.xyz", "speed/000123.txt", "train.txt", "test.txt", "meta.yaml", "frames.csv"] {
        assert_eq!(
            std::fs::read(dir.join("a").join(name)).unwrap(),
            std::fs::read(dir.join("b").join(name)).unwrap(),
            "{name}"
        );
    }
    assert!(data.write(&dir.join("a")).is_err(), "never overwrites");

    // Splits are disjoint contiguous blocks covering every frame.
    let mut all: Vec<u32> = splits.values().flatten().copied().collect();
    all.sort();
    assert_eq!(all, (0..300).collect::<Vec<_>>());
    assert!(Split::ALL.iter().all(|s| !splits[s].is_empty()));

    // Compensated with the true speed, static points sit near 0 and moving ones do not.
    let (mut stat, mut mov) = (Vec::new(), Vec::new());
    for f in frames {
        assert!((params.min_points..=params.max_points).contains(&f.points.len()), "{} points", f.points.len());
        let speed = f.ego_speed.unwrap();
        assert!((0.0..=15.0).contains(&speed));
        let v = Doppler::Radial.compensated(&f.points, speed);
        for (vi, l) in v.iter().zip(f.labels.as_ref().unwrap()) {
            if *l == 1 {
                mov.push(vi.abs())
            } else {
                stat.push(vi.abs())
            }
        }
    }
    let median = |v: &mut Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    let (ms, mm) = (median(&mut stat), median(&mut mov));
    assert!(ms < 0.2, "static median |v'| {ms}");
    assert!(mm > 1.0, "moving median |v'| {mm}");
    let speeds: Vec<f32> = frames.iter().map(|f| f.ego_speed.unwrap()).collect();
    assert!(speeds.iter().any(|s| *s < 0.1) && speeds.iter().any(|s| *s > 8.0), "stops and fast driving");

    let water = generate(&SynthParams::new(Preset::Water, Difficulty::Standard, 100, 3));
    assert!(water.frames.iter().all(|f| !f.points.is_empty()));
}

fn write_layout(dir: &Path, frames: &[(&str, &str)], speed: &[(&str, &str)], splits: &[(&str, &str)]) -> PathBuf {
    std::fs::create_dir_all(dir.join("points")).unwrap();
    std::fs::create_dir_all(dir.join("speed")).unwrap();
    for (name, text) in frames {
        std::fs::write(dir.join("points").join(name), text).unwrap();
    }
    for (name, text) in speed {
        std::fs::write(dir.join("speed").join(name), text).unwrap();
    }
    for s in ["train", "val", "test"] {
        let text = splits.iter().find(|(n, _)| *n == s).map_or("", |(_, t)| t);
        std::fs::write(dir.join(format!("{s}.txt")), text).unwrap();
    }
    dir.to_path_buf()
}

#[test]
fn bad_input_names_the_file_line_and_problem() {
    let base = common::tmpdir("bad");
    let good = "1 10 0 -2 0\n2 12 0 -3 252\n";
    let case = |name: &str, pts: &str, speed: bool, split: &str| {
        let frames = [("000001.xyz", good), ("000002.xyz", pts)];
        let sp: &[(&str, &str)] =
            if speed { &[("000001.txt", "3.0\n"), ("000002.txt", "3.0 0 0\n")] } else { &[("000001.txt", "3.0\n")] };
        err_text(moseve::read(&write_layout(&base.join(name), &frames, sp, &[("train", split)])))
    };
    let both = "000001.xyz\n000002.xyz\n";
    let e = case("malformed", "1 10 0 -2 0\n1 x 0 -2 0\n", true, both);
    assert!(e.contains("000002.xyz:2") && e.contains("`x` is not a number"), "{e}");
    let e = case("columns", "1 10 0 -2\n", true, both);
    assert!(e.contains("000002.xyz:1") && e.contains("4 columns, expected 5"), "{e}");
    let e = case("nan", "1 10 0 NaN 0\n", true, both);
    assert!(e.contains("000002.xyz:1") && e.contains("finite"), "{e}");
    let e = case("label", "1 10 0 -2 7\n", true, both);
    assert!(e.contains("label `7`"), "{e}");
    let e = case("speed", good, false, both);
    assert!(e.contains("missing speed file") && e.contains("000002.txt"), "{e}");
    let huge = write_layout(
        &base.join("huge-speed"),
        &[("000001.xyz", good)],
        &[("000001.txt", "-1e30\n")],
        &[("train", "000001.xyz\n")],
    );
    let e = err_text(moseve::read(&huge));
    assert!(e.contains("000001.txt:1") && e.contains("at most 343 m/s"), "{e}");
    let e = case("split", good, true, "000001.xyz\n000009.xyz\n");
    assert!(e.contains("train.txt:2") && e.contains("000009.xyz"), "{e}");
    let e = err_text(moseve::read(&base.join("nowhere")));
    assert!(e.contains("cannot open the dataset folder") && e.contains("No such file"), "{e}");
    std::os::unix::fs::symlink(base.join("loop-b"), base.join("loop-a")).unwrap();
    std::os::unix::fs::symlink(base.join("loop-a"), base.join("loop-b")).unwrap();
    let e = err_text(moseve::read(&base.join("loop-a")));
    assert!(e.contains("symbolic links"), "a loop of links is named as one: {e}");

    // An empty frame is a documented filter: counted, not an error.
    let dir = write_layout(
        &base.join("empty"),
        &[("000000.xyz", good), ("000010.xyz", ""), ("000020.xyz", good)],
        &[("000000.txt", "1"), ("000010.txt", "1"), ("000020.txt", "1")],
        &[("train", "000000.xyz\n000010.xyz\n000020.xyz\n")],
    );
    let ds = moseve::read(&dir).unwrap();
    let p = pairs::eve_pairs(&ds, Split::Train, 10, 0, true);
    assert_eq!(p.pairs.len(), 0);
    assert_eq!(p.dropped.get(pairs::FEW_STATIC), Some(&2));
    assert_eq!(p.dropped.get(pairs::NO_PREVIOUS), Some(&1));

    let bin = base.join("short.bin");
    std::fs::write(&bin, [0u8; 30]).unwrap();
    assert!(err_text(tj4d::read_frame(&bin)).contains("not a whole number of 8-column"));
}

#[test]
fn points_at_the_origin_give_no_nan() {
    let x = Tensor::from_slice(&[0f32, 0.0, 0.0, -1.0, 0.0, 0.0, 2.0, 1.5, 3.0, 4.0, 0.0, -2.0]).view([1, 3, 4]);
    let y = compensate(&to_xy_plane(&x), &Tensor::from_slice(&[5f32]));
    assert!(y.isfinite().all().int64_value(&[]) == 1, "{y}");
    let loss = radarmoseve::loss::eve_loss(
        &Tensor::from_slice(&[1f32]).view([1, 1]),
        &Tensor::from_slice(&[1f32]).view([1, 1]),
        &x,
        &Tensor::zeros([1, 3], (tch::Kind::Int64, tch::Device::Cpu)),
        1.0,
    );
    assert!(loss.total.double_value(&[]).is_finite());
}

#[test]
fn convert_never_writes_into_the_source() {
    use radarmoseve::data::source::SourceFormat;
    let src = common::tmpdir("convert-inside").join("recording");
    std::fs::create_dir_all(&src).unwrap();
    for fmt in [SourceFormat::Moseve, SourceFormat::Vod, SourceFormat::Tj4d, SourceFormat::Nuscenes] {
        for inside in [src.join("converted"), src.clone(), src.join("a/b")] {
            let e = err_text(radarmoseve::data::convert::convert(
                fmt,
                &src,
                &inside,
                Split::Test,
                &radarmoseve::data::source::ReadOptions::default(),
            ));
            assert!(e.contains("never writes into the source"), "{fmt:?} into {}: {e}", inside.display());
        }
    }
    assert_eq!(std::fs::read_dir(&src).unwrap().count(), 0, "nothing was written into the source");
}

#[test]
fn convert_writes_a_new_layout() {
    let Some(real) = common::shared_dir("data/real") else {
        return;
    };
    let out = common::tmpdir("convert");
    let opts = radarmoseve::data::source::ReadOptions::default();
    for (fmt, src, n) in [
        (radarmoseve::data::source::SourceFormat::Vod, "vod_example", 3),
        (radarmoseve::data::source::SourceFormat::Tj4d, "tj4d_sample", 41),
        (radarmoseve::data::source::SourceFormat::Nuscenes, "nuscenes_radar", 2),
    ] {
        let dst = out.join(src);
        assert_eq!(
            radarmoseve::data::convert::convert(fmt, &real.join(src), &dst, Split::Test, &opts).unwrap().frames,
            n
        );
        let ds = moseve::read(&dst).unwrap();
        assert_eq!(ds.split(Split::Test).len(), n);
        let stats = radarmoseve::data::stats::report(&ds, 10, 5);
        assert!(stats.contains(&format!("frames: {n}")), "{stats}");
    }
    assert_eq!(moseve::read(&out.join("vod_example")).unwrap().meta.labels, LabelKind::Pseudo);
    assert_eq!(moseve::read(&out.join("tj4d_sample")).unwrap().meta.labels, LabelKind::None);
}

#[test]
fn loader_is_deterministic_resamples_and_augments() {
    let dir = common::tmpdir("loader").join("ds");
    generate(&SynthParams::new(Preset::Road, Difficulty::Standard, 200, 4)).write(&dir).unwrap();
    let ds = Arc::new(moseve::read(&dir).unwrap());
    let p = pairs::eve_pairs(&ds, Split::Train, 10, 5, true).pairs;
    let plan = |epoch| EpochPlan {
        pairs: p.clone(),
        batch_size: 4,
        drop_last: true,
        shuffle: true,
        seed: 3108,
        epoch,
        shard: Shard::WHOLE,
    };
    let spec = SampleSpec {
        num_point: 1024,
        augment: None,
        compensation: None,
        evidence: None,
        static_weights: None,
        doppler: Default::default(),
    };
    let a: Vec<_> = batches(ds.clone(), spec.clone(), plan(0)).take(2).collect();
    let b: Vec<_> = batches(ds.clone(), spec.clone(), plan(0)).take(2).collect();
    let c: Vec<_> = batches(ds.clone(), spec.clone(), plan(1)).take(2).collect();
    assert_eq!(batches(ds.clone(), spec.clone(), plan(0)).len(), p.len() / 4);
    assert!(a[0].x1.equal(&b[0].x1) && a[1].x2.equal(&b[1].x2) && a[0].frames == b[0].frames);
    assert!(a[0].frames != c[0].frames, "another epoch shuffles anew");
    // 1024 samples of a frame with fewer points: drawn with replacement.
    assert_eq!(a[0].x1.size(), vec![4, 1024, 4]);
    let (t, _) = a[0].frames[0];
    assert!(ds.frames[&t].points.len() < 1024);
    // Speed ground truth comes with the batch.
    let s = Vec::<f32>::try_from(a[0].speed.flatten(0, -1)).unwrap();
    assert_eq!(s[0], ds.frames[&t].ego_speed.unwrap());
    // v moved into the XY plane (1/cos φ ≥ 1), unless the radar's Doppler is read as
    // horizontal (`data.doppler`): the same draw, v as it is.
    let horizontal = SampleSpec { doppler: radarmoseve::egomotion::Doppler::Horizontal, ..spec };
    let h: Vec<_> = batches(ds.clone(), horizontal, plan(0)).take(1).collect();
    let v = |x: &Tensor| x.select(-1, 3).abs();
    assert!(v(&a[0].x1).ge_tensor(&v(&h[0].x1)).all().int64_value(&[]) == 1);
    assert!(v(&a[0].x1).gt_tensor(&(v(&h[0].x1) + 1e-3)).any().int64_value(&[]) == 1, "some elevated points");
    let raw = radarmoseve::egomotion::to_xy_plane(&h[0].x1);
    assert!(raw.equal(&a[0].x1), "the radial reading is the horizontal one moved into the XY plane");
}

/// What `synth` and `convert` write reads under the authors' rules: 5-column point files,
/// split files of `NNNNNN.xyz` lines, and speed files that `np.loadtxt(f)[[0]]` indexes
/// (a file of one number is a 0-d array there, and indexing it fails).
#[test]
fn written_datasets_follow_the_reference_reading_rules() {
    let dir = common::tmpdir("reference-layout");
    let synthetic = generate(&SynthParams::new(Preset::Road, Difficulty::Standard, 30, 3));
    let data = dir.join("data");
    synthetic.write(&data).unwrap();
    let frames = &synthetic.frames;
    for split in ["train", "val", "test"] {
        for line in std::fs::read_to_string(data.join(format!("{split}.txt"))).unwrap().lines() {
            let (stem, ext) = line.split_once('.').unwrap();
            assert!(stem.len() == 6 && stem.bytes().all(|b| b.is_ascii_digit()) && ext == "xyz", "{split}: {line}");
        }
    }
    let f = &frames[7];
    let points = std::fs::read_to_string(data.join("points/000007.xyz")).unwrap();
    assert!(points.lines().all(|l| l.split_whitespace().count() == 5), "5 columns");
    let speed = std::fs::read_to_string(data.join("speed/000007.txt")).unwrap();
    let numbers: Vec<f32> = speed.split_whitespace().map(|v| v.parse().unwrap()).collect();
    assert!(numbers.len() >= 2, "{speed}");
    assert!((numbers[0] - f.ego_speed.unwrap()).abs() < 1e-3, "forward speed first");
    // The authors' loader itself, in the .venv's Python.
    let script = "import sys, numpy as np\nv = np.loadtxt(sys.argv[1])\nprint(float(v[[0]][0]))";
    if common::python_with("numpy") {
        let o = std::process::Command::new(radarmoseve::python::Python::find().program)
            .args(["-I", "-c", script])
            .arg(data.join("speed/000007.txt"))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let read: f32 = String::from_utf8_lossy(&o.stdout).trim().parse().unwrap();
        assert!((read - numbers[0]).abs() < 1e-6, "np.loadtxt(...)[[0]] reads {read}");
    }
    // And this project reads both forms, silently.
    let back = moseve::read(&data).unwrap().frames[&7].ego_speed.unwrap();
    assert!((back - f.ego_speed.unwrap()).abs() < 1e-4, "{back}");
}

/// RANSAC's consensus on a whole frame: (inliers, of which moving).
fn ransac_consensus(f: &radarmoseve::data::Frame, threshold: f64) -> (usize, usize) {
    let pts = Doppler::Radial.xy_plane_points(&f.points);
    let Some(fit) = ransac_ego_velocity(&pts, threshold, 200, f.number as u64) else {
        return (0, 0);
    };
    let labels = f.labels.as_ref().unwrap();
    pts.iter().zip(labels).fold((0, 0), |(n, m), (p, &l)| match fit.residual(p) {
        Some(r) if r.abs() < threshold => (n + 1, m + l as usize),
        _ => (n, m),
    })
}

#[test]
fn hard_synthetic_data_has_its_failure_modes_and_categories() {
    let params = SynthParams::new(Preset::Road, Difficulty::Hard, 900, 21);
    let data = generate(&params);
    assert!(generate(&params).frames == data.frames, "the same seed gives the same frames");
    // Every parameter is in meta.yaml: it reads back as the same parameters.
    let back: SynthParams = serde_yaml::from_value(data.meta.extra["generator"].clone()).unwrap();
    assert_eq!(back, params);

    let dir = common::tmpdir("hard").join("ds");
    data.write(&dir).unwrap();
    let ds = moseve::read(&dir).unwrap();
    assert_eq!(ds.categories.len(), 900, "frames.csv names every frame");
    let count = |c| ds.categories.values().filter(|&&k| k == c).count();
    let (normal, dominated, sparse) =
        (count(Category::Normal), count(Category::MovingDominated), count(Category::Sparse));
    assert!(
        normal > 900 / 3 && dominated >= 20 && sparse >= 20,
        "{normal} normal, {dominated} dominated, {sparse} sparse"
    );

    // Where moving points form the largest consistent set, RANSAC's consensus is mostly
    // moving points; in normal frames it is mostly static.
    let th = SynthParams::new(Preset::Road, Difficulty::Hard, 1, 1).category_tolerance;
    let mostly_moving = |c: Category| {
        let frames: Vec<_> = ds.frames.values().filter(|f| ds.categories[&f.number] == c).collect();
        let hits = frames
            .iter()
            .filter(|f| {
                let (n, m) = ransac_consensus(f, th);
                2 * m > n
            })
            .count();
        hits as f64 / frames.len() as f64
    };
    let (in_dominated, in_normal) = (mostly_moving(Category::MovingDominated), mostly_moving(Category::Normal));
    assert!(in_dominated > 0.8, "RANSAC follows moving points in {in_dominated:.2} of moving-dominated frames");
    assert!(in_normal < 0.1, "and in {in_normal:.2} of normal frames");

    // Occlusion hides scatterers in every stretch of the sequence.
    let csv = std::fs::read_to_string(dir.join("frames.csv")).unwrap();
    let occluded: Vec<usize> = csv.lines().skip(1).map(|l| l.rsplit(',').next().unwrap().parse().unwrap()).collect();
    assert!(occluded.iter().filter(|&&n| n > 0).count() > 900 * 9 / 10);

    // The water preset has its hard setting too, and bad category files are refused.
    let water = generate(&SynthParams::new(Preset::Water, Difficulty::Hard, 300, 2));
    assert!(water.count(Category::Sparse) > 0 && water.frames.iter().all(|f| !f.points.is_empty()));
    std::fs::write(dir.join("frames.csv"), "frame,category\n3,easy\n").unwrap();
    let e = err_text(moseve::read(&dir));
    assert!(e.contains("frames.csv:2") && e.contains("easy"), "{e}");
}

#[test]
fn synth_overrides_name_the_bad_key() {
    let p = SynthParams::new(Preset::Road, Difficulty::Hard, 10, 1);
    let set = p.clone().with_overrides(&["doppler_unambiguous=13.9".into()]).unwrap();
    assert_eq!(set.doppler_unambiguous, 13.9);
    let e = format!("{:#}", p.clone().with_overrides(&["doppler_noize=1".into()]).unwrap_err());
    assert!(e.contains("doppler_noize") && e.contains("doppler_noise"), "{e}");
    assert!(p.with_overrides(&["occlusion=maybe".into()]).is_err());
}

/// The calibration statistics recover the generator's own Doppler noise (Gaussian noise
/// plus uniform quantisation; angle noise adds a little, as it does on a real sensor), and
/// read the real samples where they are present.
#[test]
fn calibration_measures_the_doppler_noise_it_is_set_to() {
    use radarmoseve::commands::calibrate::measure;
    // The share of points off the fit, measured (deterministic for the seed): standard 0.485
    // (clutter and moving points of the standard road), hard 0.0585; held within 20 %.
    for (difficulty, expected, off_fit) in [(Difficulty::Standard, 0.07f64, 0.485), (Difficulty::Hard, 0.05, 0.0585)] {
        let p = SynthParams::new(Preset::Road, difficulty, 400, 5);
        let want = (expected.powi(2) + p.doppler_resolution.powi(2) / 12.0).sqrt();
        assert_eq!(p.doppler_noise, expected);
        let c = measure(&generate(&p).frames);
        println!(
            "{difficulty:?}: σ {} (set {want}), off-fit share {}, points {:?}",
            c.residual_sigma, c.off_fit, c.points
        );
        assert!(
            c.residual_sigma > 0.95 * want && c.residual_sigma < 1.25 * want,
            "{difficulty:?}: σ {} for {want}",
            c.residual_sigma
        );
        assert!((c.off_fit - off_fit).abs() < 0.2 * off_fit && c.points[1] > 20.0, "{difficulty:?}: {c:?}");
    }
    let Some(real) = common::shared_dir("data/real") else { return };
    let rec = radarmoseve::data::source::read(
        radarmoseve::data::source::SourceFormat::Tj4d,
        &real.join("tj4d_sample"),
        &Default::default(),
    )
    .unwrap();
    let c = measure(&rec.frames);
    assert_eq!(c.frames, 41);
    println!("TJ4D: σ {}, off-fit share {}", c.residual_sigma, c.off_fit);
    // Measured on these 41 frames: σ 0.0542 m/s, off-fit share 0.0451; held within 20 %.
    assert!((c.residual_sigma - 0.0542).abs() < 0.2 * 0.0542, "{c:?}");
    assert!((c.off_fit - 0.0451).abs() < 0.2 * 0.0451, "{c:?}");
}

/// The generator's parameters have ranges and a sequence has a size bound: parameters
/// that once took 13–20 GB, hung, panicked or wrote NaN velocities are refused by name.
#[test]
fn generator_parameters_out_of_range_are_refused_by_name() {
    for preset in [Preset::Road, Preset::Water] {
        for difficulty in [Difficulty::Standard, Difficulty::Hard] {
            SynthParams::new(preset, difficulty, 800, 1).validate().unwrap();
        }
    }
    let p = SynthParams::new(Preset::Road, Difficulty::Hard, 50, 1);
    for (set, key) in [
        ("max_sensor_speed=1e308", "max_sensor_speed"),
        ("max_range=.inf", "max_range"),
        ("spurious_per_frame=1e12", "spurious_per_frame"),
        ("max_sensor_speed=-5", "max_sensor_speed"),
        ("doppler_noise=.nan", "doppler_noise"),
        ("doppler_noise=-1", "doppler_noise"),
        ("ghost_rate=-1", "ghost_rate"),
        ("detection_probability=2", "detection_probability"),
        ("block_frames=0", "block_frames"),
        ("min_points=600", "min_points"),
    ] {
        let e = format!("{:#}", p.clone().with_overrides(&[set.into()]).unwrap_err());
        assert!(e.contains(key), "{set}: {e}");
    }
    let e = format!("{:#}", SynthParams::new(Preset::Road, Difficulty::Hard, 100_000_000, 1).validate().unwrap_err());
    assert!(e.contains("more than the 50000000"), "{e}");
    let e = format!("{:#}", SynthParams::new(Preset::Road, Difficulty::Hard, 0, 1).validate().unwrap_err());
    assert!(e.contains("--frames 0"), "{e}");
}

/// The recorded motion is the motion the Doppler shows: in turning frames of the hard
/// road (|ω| > 0.1 rad/s), the planar RANSAC fit on every point gives the lateral speed
/// `motion.csv` records (ω × mount offset, not 0), and its forward speed.
#[test]
fn the_recorded_lateral_speed_is_the_one_the_doppler_shows() {
    use radarmoseve::egomotion::{ransac_adaptive, Adaptive};
    let synthetic = generate(&SynthParams::new(Preset::Road, Difficulty::Hard, 400, 3108));
    let a = Adaptive { threshold: 0.15, confidence: 0.9999, max_iterations: 5000 };
    let mut errors = Vec::new();
    for (f, m) in synthetic.frames.iter().zip(&synthetic.motion) {
        if m.yaw_rate.abs() <= 0.1 || f.points.len() < 20 {
            continue;
        }
        let fit = ransac_adaptive(&Doppler::Radial.xy_plane_points(&f.points), &a, f.number as u64).unwrap();
        assert!(m.lateral.abs() > 0.05, "frame {}: a turn moves the sensor sideways", f.number);
        errors.push(((fit.velocity[0] - m.lateral).abs(), (fit.velocity[1] - m.forward).abs()));
    }
    assert!(errors.len() > 20, "{} turning frames", errors.len());
    let median = |k: usize| {
        let mut e: Vec<f64> = errors.iter().map(|e| if k == 0 { e.0 } else { e.1 }).collect();
        e.sort_by(f64::total_cmp);
        e[e.len() / 2]
    };
    assert!(median(0) < 0.1 && median(1) < 0.1, "median errors: lateral {} forward {}", median(0), median(1));
    // Zero instead of the recorded lateral speed is far off in the same frames.
    let zero: f64 = synthetic
        .frames
        .iter()
        .zip(&synthetic.motion)
        .filter(|(_, m)| m.yaw_rate.abs() > 0.1)
        .map(|(_, m)| m.lateral.abs())
        .sum::<f64>()
        / errors.len() as f64;
    assert!(zero > 3.0 * median(0), "mean |lateral| {zero} vs the fit's median error {}", median(0));
}

/// Stratified split blocks (the hard setting's default) give every split each category
/// near its share of the sequence; the pattern keeps the splits the earlier datasets had.
#[test]
fn stratified_splits_hold_every_category_in_its_share() {
    use radarmoseve::data::synth::SplitAssignment;
    let mut p = SynthParams::new(Preset::Road, Difficulty::Hard, 800, 3108);
    assert_eq!(p.split_assignment, SplitAssignment::Stratified, "the hard setting's default");
    let standard = SynthParams::new(Preset::Road, Difficulty::Standard, 800, 3108);
    assert_eq!(standard.split_assignment, SplitAssignment::Pattern);
    p.block_frames = 50;
    p.split_assignment = SplitAssignment::Pattern;
    let pattern = generate(&p);
    // The pattern: blocks 2, 9 (val) and 5, 12 (test) of 16.
    assert_eq!(pattern.splits[&Split::Test][0], 250);
    assert_eq!(pattern.splits[&Split::Val][..2], [100, 101]);
    p.split_assignment = SplitAssignment::Stratified;
    let s = generate(&p);
    assert_eq!(s.frames, pattern.frames, "only the split lists differ");
    let share = |frames: &[u32], c: Category| {
        frames.iter().filter(|f| s.notes[**f as usize].category == c).count() as f64 / frames.len() as f64
    };
    let all: Vec<u32> = (0..800).collect();
    for c in [Category::MovingDominated, Category::Sparse] {
        let overall = share(&all, c);
        // Blocks of 50 frames, three of them in each of val and test: a split's share
        // cannot be exact, but it stays within a factor of 2 of the sequence's, and nearer
        // than the pattern's farthest split.
        let off = |splits: &std::collections::BTreeMap<Split, Vec<u32>>| {
            Split::ALL.iter().map(|sp| (share(&splits[sp], c) - overall).abs()).fold(0.0, f64::max)
        };
        for split in Split::ALL {
            let got = share(&s.splits[&split], c);
            eprintln!(
                "{split}: {got:.3} {c} against {overall:.3} overall (pattern {:.3})",
                share(&pattern.splits[&split], c)
            );
            assert!((0.5..=2.0).contains(&(got / overall)), "{split}: {got:.3} {c} against {overall:.3} overall");
        }
        assert!(
            off(&s.splits) < off(&pattern.splits),
            "{c}: stratified off by {}, the pattern by {}",
            off(&s.splits),
            off(&pattern.splits)
        );
        let pattern_test = share(&pattern.splits[&Split::Test], c);
        assert!((pattern_test - overall).abs() > 0.05, "the pattern's test split is off: {pattern_test} vs {overall}");
    }
    let sizes: Vec<usize> = Split::ALL.iter().map(|sp| s.splits[sp].len()).collect();
    assert_eq!(sizes, vec![500, 150, 150]);
}

/// A raw recording read as the RadarMOSEVE layout (the default `--from`) fails with the
/// format it surely is in and the flag that reads it.
#[test]
fn a_raw_recording_read_as_the_layout_names_the_format_to_use() {
    let dir = common::tmpdir("guess");
    std::fs::create_dir_all(dir.join("training/velodyne")).unwrap();
    let out = std::process::Command::new(common::bin()).args(["data", "calibrate"]).arg(&dir).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("looks like a tj4d recording") && err.contains("--from tj4d"),
        "{err}"
    );
    let plain = common::tmpdir("guess-none");
    let out = std::process::Command::new(common::bin()).args(["data", "calibrate"]).arg(&plain).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && !err.contains("looks like") && err.contains("train.txt"), "{err}");
}

/// MOS's samples with the Doppler-fit head's static weights (`model.mos_static_weight`):
/// each sampled point takes the weight the head gave it, after the evidence's two
/// columns, clipped as MOS takes it; and in both frames of the pair.
#[test]
fn mos_samples_carry_the_static_weight_of_each_of_their_points() {
    use radarmoseve::data::StaticWeights;
    use radarmoseve::egomotion::Velocity;
    let dir = common::tmpdir("static-weights").join("ds");
    generate(&SynthParams::new(Preset::Road, Difficulty::Standard, 40, 5)).write(&dir).unwrap();
    let ds = Arc::new(moseve::read(&dir).unwrap());
    // A weight that no other point of the frame shares, some of them above the clip at 10.
    let weight = |p: &[f32]| (p[0] * 7.0 + p[1] * 3.0).abs() % 12.0;
    let frames = ds.frames.values();
    let weighed: StaticWeights =
        frames.map(|f| (f.number, f.points.iter().map(|p| [p[0], p[1], p[2], weight(p)]).collect())).collect();
    let speeds = ds.frames.keys().map(|&f| (f, Velocity { forward: 5.0, lateral: 0.0, sigma: Some([0.2, 0.3]) }));
    let spec = SampleSpec {
        num_point: 128,
        augment: None,
        compensation: Some(Arc::new(speeds.collect())),
        evidence: Some(radarmoseve::egomotion::Evidence { band: 0.15, margin: None, support: None }),
        static_weights: Some(Arc::new(weighed)),
        doppler: Default::default(),
    };
    let plan = EpochPlan {
        pairs: pairs::eve_pairs(&ds, Split::Train, 10, 5, true).pairs,
        batch_size: 2,
        drop_last: true,
        shuffle: false,
        seed: 1,
        epoch: 0,
        shard: Shard::WHOLE,
    };
    let b = batches(ds.clone(), spec, plan).next().unwrap();
    for x in [&b.x1, &b.x2] {
        assert_eq!(x.size(), vec![2, 128, 7], "x, y, z, v', the evidence's two columns, the weight");
        let rows = Vec::<f32>::try_from(x.flatten(0, -1)).unwrap();
        for r in rows.chunks(7) {
            assert_eq!(r[6], weight(r).min(10.0), "{r:?}");
        }
    }
}

/// The origins the generator writes explain its labels and what a threshold on |v'| with
/// the true velocity gets wrong: ghosts and spurious points carry a mover's or a random
/// Doppler, clutter and the static world none.
#[test]
fn every_synthetic_point_has_an_origin_that_explains_its_label_and_doppler() {
    use radarmoseve::data::origins::Origin;
    let params = SynthParams::new(Preset::Road, Difficulty::Hard, 300, 21);
    let dir = common::tmpdir("origins").join("ds");
    generate(&params).write(&dir).unwrap();
    let ds = moseve::read(&dir).unwrap();
    assert_eq!(ds.origins.len(), ds.frames.len(), "origins.csv names every listed frame");
    let mut share_above = std::collections::BTreeMap::<Origin, (usize, usize)>::new();
    for f in ds.frames.values() {
        let origins = &ds.origins[&f.number];
        let labels = f.labels.as_ref().unwrap();
        assert_eq!(origins.len(), f.points.len());
        for (o, &l) in origins.iter().zip(labels) {
            assert_eq!(*o == Origin::Mover, l == 1, "frame {}: a {} labelled {l}", f.number, o.name());
        }
        let m = ds.motion[&f.number];
        let v = Doppler::Radial.compensated_planar(&f.points, [m.lateral, m.forward]);
        for (o, v) in origins.iter().zip(v) {
            let e = share_above.entry(*o).or_default();
            e.0 += (v.abs() > params.moving_threshold as f32) as usize;
            e.1 += 1;
        }
    }
    let share = |o: Origin| share_above.get(&o).map_or(f64::NAN, |&(k, n)| k as f64 / n as f64);
    for o in [Origin::World, Origin::Mover, Origin::Ghost, Origin::Clutter, Origin::Spurious] {
        assert!(share_above.get(&o).is_some_and(|&(_, n)| n > 0), "no {} point in 300 hard road frames", o.name());
    }
    assert!(share(Origin::World) < 0.05 && share(Origin::Clutter) < 0.05, "{share_above:?}");
    assert!(share(Origin::Ghost) > 0.5 && share(Origin::Spurious) > 0.5, "{share_above:?}");
    // A row that no longer fits its frame's points is left out (a note names it); a letter
    // that is no origin is refused by name.
    let first = *ds.frames.keys().next().unwrap();
    std::fs::write(dir.join("origins.csv"), format!("frame,origins\n{first},w\n")).unwrap();
    assert!(moseve::read(&dir).unwrap().origins.is_empty());
    std::fs::write(dir.join("origins.csv"), format!("frame,origins\n{first},q\n")).unwrap();
    let e = err_text(moseve::read(&dir));
    assert!(e.contains("origins.csv:2") && e.contains("`q` is not an origin"), "{e}");
}
