//! ROS 2 bags: written by Foxglove's Python packages (an independent writer), read here
//! through `convert`, `data inspect` and `infer`, and `infer`'s own bag read back in
//! Python, field by field. Skipped, counted, where the packages are not installed.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/mcap/bag.py");
const MODULES: &str = "mcap, mcap_ros2, zstandard, lz4";
/// How far (m/s) full-frame RANSAC may be from the truth on the writer's synthetic frames.
const RANSAC_BOUND: f32 = 0.1;
/// The writer's first stamp and period (10 Hz).
const T0: i64 = 1_700_000_000_000_000_005;
const PERIOD: i64 = 100_000_000;

/// Writes `data` as a bag with the Python writer.
fn write_bag(data: &Path, bag: &Path, extra: &[&str]) {
    let out = Command::new(radarmoseve::python::Python::find().program)
        .arg(SCRIPT)
        .arg("write")
        .arg(data)
        .arg(bag)
        .args(extra)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// The binary's output, and whether it succeeded.
fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(common::bin()).args(args).output().unwrap();
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

fn ok(args: &[&str]) -> String {
    let (success, text) = run(args);
    assert!(success, "{args:?} failed:\n{text}");
    text
}

fn fails(args: &[&str]) -> String {
    let (success, text) = run(args);
    assert!(!success, "{args:?} succeeded:\n{text}");
    text
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A 30-frame synthetic sequence, written as a RadarMOSEVE folder.
fn dataset(dir: &Path) -> PathBuf {
    common::synth(dir, 30, 5)
}

#[test]
fn a_bag_from_an_independent_writer_converts_to_the_frames_it_was_written_from() {
    if !common::python_with(MODULES) {
        return;
    }
    let dir = common::tmpdir("mcap-convert");
    let data = dataset(&dir);
    let bag = dir.join("rear.mcap");
    // A rear-mounted radar (yaw 180° on /tf_static): the writer stores the points in the
    // turned sensor frame; odometry is missing for clouds 3 and 7, cloud 12 is dropped.
    write_bag(&data, &bag, &["--mount-yaw", "180", "--drop-odom", "3", "7", "--drop-cloud", "12"]);
    let listing = ok(&["data", "inspect", s(&bag)]);
    for line in [
        "/radar/points  sensor_msgs/msg/PointCloud2  (cdr, 29 messages)",
        "field v_r: float32 at byte 13",
        "/odom  nav_msgs/msg/Odometry",
    ] {
        assert!(listing.contains(line), "{listing}");
    }
    let conv = dir.join("conv");
    let said = ok(&["convert", "--from", "mcap", s(&bag), "--to", s(&conv), "--label-field", "label"]);
    assert!(said.contains("wrote 27 frames") && said.contains("left out 2 frames with no ego speed"), "{said}");
    let (orig, back) =
        (radarmoseve::data::moseve::read(&data).unwrap(), radarmoseve::data::moseve::read(&conv).unwrap());
    assert_eq!(back.meta.extra["clouds_without_a_twist"].as_u64(), Some(2));
    assert!(back.meta.extra["mount"].as_str().unwrap().starts_with("radar in base_link"));
    let numbers: Vec<u32> = back.frames.keys().copied().collect();
    let expected: Vec<u32> = (0..30).filter(|n| ![3, 7, 12].contains(n)).collect();
    assert_eq!(numbers, expected, "frames keep their slot at 10 Hz: the dropped cloud leaves a gap");
    for (n, f) in &back.frames {
        let o = &orig.frames[n];
        assert_eq!(f.points.len(), o.points.len(), "frame {n}");
        // Turned back into the vehicle's axes by the mounting: the writer's own points.
        for (p, q) in f.points.iter().zip(&o.points) {
            assert!(p.iter().zip(q).all(|(a, b)| (a - b).abs() < 2e-3), "frame {n}: {p:?} vs {q:?}");
        }
        assert_eq!(f.labels, o.labels, "frame {n}");
        let (speed, truth) = (f.ego_speed.unwrap(), o.ego_speed.unwrap());
        assert!(
            truth > 0.5 && (speed - truth).abs() < 1e-3,
            "frame {n}: the rear radar's forward speed {speed} vs {truth}"
        );
    }
}

#[test]
fn compressed_chunks_integer_doppler_and_padded_points_read_alike() {
    if !common::python_with(MODULES) {
        return;
    }
    let dir = common::tmpdir("mcap-layouts");
    let data = dataset(&dir);
    let orig = radarmoseve::data::moseve::read(&data).unwrap();
    for (name, extra, read) in [
        ("lz4", vec!["--compression", "lz4", "--frames", "5"], vec![]),
        ("none", vec!["--compression", "none", "--frames", "5", "--extra-step", "7"], vec![]),
        (
            "int16",
            vec!["--dtype", "int16", "--scale", "0.01", "--doppler-field", "velocity", "--frames", "5"],
            vec!["--doppler-scale", "0.01"],
        ),
        ("f64", vec!["--dtype", "float64", "--doppler-field", "radial_velocity", "--frames", "5"], vec![]),
    ] {
        let bag = dir.join(format!("{name}.mcap"));
        write_bag(&data, &bag, &extra);
        let conv = dir.join(format!("conv-{name}"));
        let mut args = vec!["convert", "--from", "mcap", s(&bag), "--to", s(&conv)];
        args.extend(read);
        ok(&args);
        let back = radarmoseve::data::moseve::read(&conv).unwrap();
        assert_eq!(back.frames.len(), 5, "{name}");
        for (n, f) in &back.frames {
            for (p, q) in f.points.iter().zip(&orig.frames[n].points) {
                // int16 in cm/s rounds the Doppler to 0.005 m/s.
                assert!((p[3] - q[3]).abs() < 6e-3 && (p[1] - q[1]).abs() < 1e-3, "{name} frame {n}: {p:?} vs {q:?}");
            }
        }
    }
}

#[test]
fn malformed_bags_get_errors_that_say_what_is_wrong() {
    if !common::python_with(MODULES) {
        return;
    }
    let dir = common::tmpdir("mcap-malformed");
    let data = dataset(&dir);
    let bag = dir.join("good.mcap");
    write_bag(&data, &bag, &["--frames", "6"]);
    let to = |name: &str| dir.join(name).display().to_string();

    let bytes = std::fs::read(&bag).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = fails(&["convert", "--from", "mcap", s(&cut), "--to", &to("a")]);
    assert!(err.contains("cut.mcap") && (err.contains("truncated or corrupt") || err.contains("not an MCAP")), "{err}");

    let err = fails(&["convert", "--from", "mcap", s(&bag), "--to", &to("b"), "--topic", "/odom"]);
    assert!(err.contains("topic /odom is a nav_msgs/msg/Odometry, not a sensor_msgs/msg/PointCloud2"), "{err}");
    let err = fails(&["convert", "--from", "mcap", s(&bag), "--to", &to("c"), "--doppler-field", "speed"]);
    assert!(err.contains("no field `speed` (fields: x, y, z, v_r, label, rcs)"), "{err}");
    let err = fails(&["convert", "--from", "mcap", s(&bag), "--to", &to("d"), "--speed-topic", "/gps"]);
    assert!(err.contains("no topic /gps; speed topics here: /odom"), "{err}");

    let odd = dir.join("odd.mcap");
    write_bag(&data, &odd, &["--frames", "3", "--doppler-field", "power"]);
    let err = fails(&["convert", "--from", "mcap", s(&odd), "--to", &to("e")]);
    assert!(
        err.contains("no Doppler field among v_r, velocity, doppler, radial_velocity, vr")
            && err.contains("--doppler-field"),
        "{err}"
    );

    let short = dir.join("short.mcap");
    write_bag(&data, &short, &["--frames", "3", "--extra-step", "-6"]);
    let err = fails(&["convert", "--from", "mcap", s(&short), "--to", &to("f")]);
    assert!(err.contains("message 0") && err.contains("field `v_r` ends at byte 17, past point_step 16"), "{err}");
    for name in ["a", "b", "c", "d", "e", "f"] {
        assert!(!dir.join(name).exists(), "a failed convert leaves nothing behind ({name})");
    }
}

/// Rows of a CSV file as Python's `csv` reads them.
fn python_csv(text: &str) -> Vec<Vec<String>> {
    let code = "import csv, json, sys; print(json.dumps(list(csv.reader(sys.stdin))))";
    let mut child = Command::new(radarmoseve::python::Python::find().program)
        .args(["-c", code])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write as _;
    child.stdin.take().unwrap().write_all(text.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn infer_writes_a_bag_that_python_reads_back_frame_by_frame() {
    if !common::python_with(MODULES) {
        return;
    }
    let dir = common::tmpdir("mcap-infer");
    let data = dataset(&dir);
    // The Doppler-fit head with planar ego-motion: a σ and a lateral speed with its σ.
    common::make_run_with(&dir.join("run"), &["model.eve_head=doppler_fit".into(), "model.ego_motion=planar".into()]);
    let bag = dir.join("in.mcap");
    write_bag(&data, &bag, &["--mount-yaw", "180"]);
    let out = dir.join("out.mcap");
    // The tiny config's a is 10 frames; at 10 Hz the bag's rate gives the same, and an
    // override must win: a = 5 predicts frames 10–29.
    let said = ok(&[
        "infer",
        "--run",
        s(&dir.join("run")),
        "--data",
        s(&bag),
        "--format",
        "mcap",
        "--out",
        s(&out),
        "data.frame_interval=5",
    ]);
    assert!(
        said.contains("20 predicted, 10 without enough history") && said.contains("a = 5 from the override"),
        "{said}"
    );
    let read =
        Command::new(radarmoseve::python::Python::find().program).arg(SCRIPT).arg("read").arg(&out).output().unwrap();
    assert!(read.status.success(), "{}", String::from_utf8_lossy(&read.stderr));
    let back: serde_json::Value = serde_json::from_slice(&read.stdout).unwrap();
    let (clouds, twists) = (back["clouds"].as_array().unwrap(), back["twists"].as_array().unwrap());
    assert_eq!((clouds.len(), twists.len()), (20, 20));

    let table = python_csv(back["attachments"]["summary.csv"].as_str().unwrap());
    assert!(table.iter().all(|r| r.len() == table[0].len()), "a constant field count: {table:?}");
    assert_eq!(table[0][..4], ["frame", "points", "status", "predicted_speed"]);
    let predicted: Vec<&Vec<String>> = table[1..].iter().filter(|r| r[2] == "ok").collect();
    let infer_yaml = back["attachments"]["infer.yaml"].as_str().unwrap();
    assert!(infer_yaml.contains("frame_interval: 5"), "{infer_yaml}");

    let input = radarmoseve::data::moseve::read(&data).unwrap();
    let read_in =
        Command::new(radarmoseve::python::Python::find().program).arg(SCRIPT).arg("read").arg(&bag).output().unwrap();
    assert!(read_in.status.success(), "{}", String::from_utf8_lossy(&read_in.stderr));
    let bag_in: serde_json::Value = serde_json::from_slice(&read_in.stdout).unwrap();
    let clouds_in: BTreeMap<i64, &serde_json::Value> =
        bag_in["clouds"].as_array().unwrap().iter().map(|c| (c["stamp"].as_i64().unwrap(), c)).collect();
    let mut ransac_errors = Vec::new();
    for ((c, t), row) in clouds.iter().zip(twists).zip(predicted) {
        let n: i64 = row[0].parse().unwrap();
        assert_eq!(c["stamp"].as_i64().unwrap(), T0 + n * PERIOD, "the input's stamp");
        assert_eq!(c["frame_id"], "radar", "the input's frame id");
        assert_eq!(t["stamp"], c["stamp"]);
        assert_eq!(t["frame_id"], "radar", "the velocity is the sensor's, in the sensor's frame");
        let names: Vec<&str> = c["fields"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
        assert_eq!(names, ["x", "y", "z", "v_r", "label", "rcs", "moving_prob", "moving"], "every input field kept");
        let pts = c["points"].as_array().unwrap();
        let frame = &input.frames[&(n as u32)];
        let pts_in = clouds_in[&c["stamp"].as_i64().unwrap()]["points"].as_array().unwrap();
        assert_eq!(pts.len(), frame.points.len(), "every input point of frame {n}");
        assert_eq!(pts.len(), pts_in.len());
        for ((p, q), p_in) in pts.iter().zip(&frame.points).zip(pts_in) {
            let prob = p["moving_prob"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&prob) && p["moving"].as_u64() == Some((prob > 0.5) as u64));
            for field in ["x", "y", "z", "v_r", "label", "rcs"] {
                assert_eq!(p[field], p_in[field], "frame {n}: the input's {field}, bit for bit");
            }
            // The rear radar's own frame: ROS x = −forward, y = right.
            let (x, y) = (p["x"].as_f64().unwrap() as f32, p["y"].as_f64().unwrap() as f32);
            assert!((x + q[1]).abs() < 1e-3 && (y - q[0]).abs() < 1e-3, "frame {n}: ({x}, {y}) vs {q:?}");
        }
        // The velocity in the rear radar's frame: x = −forward, y = the lateral speed (to the
        // vehicle's right, the radar's left), with the σs on the diagonal.
        let cell = |i: usize| -> f64 { row[i].parse().unwrap() };
        let (speed, sigma, lateral, lateral_sigma) = (cell(3), cell(4), cell(10), cell(11));
        let linear: Vec<f64> = t["linear"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert!((linear[0] + speed).abs() < 1e-4 && (linear[1] - lateral).abs() < 1e-4, "{linear:?} vs {row:?}");
        assert!(lateral.abs() > 1e-4, "frame {n}: a lateral speed to check");
        let cov: Vec<f64> = t["covariance"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let near = |a: f64, b: f64| (a - b).abs() <= 1e-3 * b.max(1e-3);
        assert!(near(cov[0], sigma * sigma) && near(cov[7], lateral_sigma * lateral_sigma), "frame {n}: {cov:?}");
        assert!(cov[1].abs() < 1e-9 && cov[14].abs() < 1e-9, "planar: no cross term, no vertical variance");
        assert!([21, 28, 35].iter().all(|&i| cov[i] == -1.0), "the angular velocity is not estimated");
        let (ransac, truth): (f32, f32) = (row[8].parse().unwrap(), row[9].parse().unwrap());
        assert!((truth - frame.ego_speed.unwrap()).abs() < 1e-3, "the odometry's speed as the truth column");
        ransac_errors.push((ransac - truth).abs());
    }
    // Full-frame RANSAC on these synthetic frames: their Doppler noise puts it within a few
    // cm/s of the truth; a wrong frame, axis or sign would be off by metres per second.
    let worst = ransac_errors.iter().copied().fold(0.0, f32::max);
    eprintln!("full-frame RANSAC against the odometry: worst {worst:.4} m/s over {} frames", ransac_errors.len());
    assert!(worst < RANSAC_BOUND, "full-frame RANSAC off by up to {worst} m/s: {ransac_errors:?}");

    // The same frames into a folder: summary.csv parses with Python's csv at a constant
    // field count, although the status of the frames without history holds a comma.
    let folder = dir.join("out-folder");
    ok(&["infer", "--run", s(&dir.join("run")), "--data", s(&bag), "--format", "mcap", "--out", s(&folder)]);
    let rows = python_csv(&std::fs::read_to_string(folder.join("summary.csv")).unwrap());
    assert_eq!(rows.len(), 31);
    assert!(rows.iter().all(|r| r.len() == 12), "{rows:?}");
    assert!(rows[1][2].contains("no history (the stream needs the 20 consecutive frames"), "{:?}", rows[1]);
    let yaml = std::fs::read_to_string(folder.join("infer.yaml")).unwrap();
    assert!(
        yaml.contains("frame_interval: 10") && yaml.contains("the recording rate of 10.00 Hz (about 1 s of frames)"),
        "{yaml}"
    );
    assert!(fails(&["infer", "--run", s(&dir.join("run")), "--data", s(&bag), "--format", "mcap", "--out", s(&out)])
        .contains("already exists"));
}
