//! TorchScript export checked against two real clients: Python's `torch.jit.load` and tch's
//! `CModule`, on inputs the export never saw.

mod common;

use radarmoseve::commands::export::export;
use radarmoseve::commands::infer::{InferMode, InferSummary, Input};
use radarmoseve::predict::{Deployable, Limits};
use radarmoseve::run::RunDir;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use tch::{CModule, Device, IValue, Kind, Tensor};

const FRAMES2: InferMode = InferMode::Frames { votes: 2 };
/// `infer`'s defaults.
const LIMITS: Limits = Limits { max_sigma: 1.0, max_step: 1.0 };

/// `infer` over a RadarMOSEVE folder with the default limits and no overrides.
fn infer_moseve(run: &Path, data: &Path, out: &Path, mode: InferMode) -> anyhow::Result<InferSummary> {
    let read = radarmoseve::data::source::ReadOptions::default();
    let input = Input { path: data, format: radarmoseve::data::source::SourceFormat::Moseve, read: &read };
    radarmoseve::commands::infer::infer(run, &input, out, mode, LIMITS, &[])
}

fn frame(n: i64, seed: i64) -> Tensor {
    tch::manual_seed(seed);
    let u = Tensor::rand([1, n, 4], (Kind::Float, Device::Cpu));
    u * Tensor::from_slice(&[30f32, 40.0, 3.0, 12.0]) + Tensor::from_slice(&[-15f32, 2.0, -1.0, -9.0])
}

fn rel(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).norm().double_value(&[]) / b.norm().double_value(&[]).max(1e-12)
}

#[test]
fn exported_models_agree_with_rust_in_python_and_tch() {
    let dir = common::tmpdir("export");
    let cfg = common::make_run(&dir.join("run"));
    let paths = export(&dir.join("run"), Some(&dir.join("out")), false, &[]).unwrap();
    assert!(export(&dir.join("run"), Some(&dir.join("out")), false, &[]).is_err(), "never overwrites without --force");

    // Inputs the export never saw (it traced with seeds 100–102).
    let p: Vec<Tensor> = (0..3).map(|i| frame(cfg.num_point, 7 + i)).collect();
    let run = RunDir { root: dir.join("run") };
    let d = Deployable::from_run(&cfg, &run, radarmoseve::neighbours::NeighbourBackend::Torch, Device::Cpu).unwrap();
    let (speed, logits) = tch::no_grad(|| d.forward(&p[0], &p[1], &p[2]));
    let xy: Vec<Tensor> = p.iter().map(radarmoseve::egomotion::to_xy_plane).collect();
    let eve = tch::no_grad(|| d.eve(&xy[0], &xy[1]));
    assert_eq!(logits.size(), vec![1, cfg.num_point, 2]);

    // tch's CModule.
    let moseve = CModule::load(&paths[2]).unwrap();
    let out = moseve.forward_is(&p.iter().map(|t| IValue::Tensor(t.shallow_clone())).collect::<Vec<_>>()).unwrap();
    let IValue::Tuple(items) = out else { panic!("moseve.pt returns a pair, got {out:?}") };
    let (IValue::Tensor(s), IValue::Tensor(l)) = (&items[0], &items[1]) else { panic!("tensors expected") };
    assert!(
        rel(s, &speed) < 1e-5 && rel(l, &logits) < 1e-5,
        "tch: speed {} logits {}",
        rel(s, &speed),
        rel(l, &logits)
    );
    let e = CModule::load(&paths[0]).unwrap().forward_ts(&[&xy[0], &xy[1]]).unwrap();
    assert!(rel(&e, &eve) < 1e-5);

    // Python's torch.jit.load, from the .venv.
    let inputs = dir.join("inputs.safetensors");
    Tensor::write_safetensors(&[("p0", &p[0]), ("p1", &p[1]), ("p2", &p[2])], &inputs).unwrap();
    let outputs = dir.join("outputs.safetensors");
    let script = r#"
import sys, torch
from safetensors.torch import load_file, save_file
x = load_file(sys.argv[1])
m = torch.jit.load(sys.argv[2] + "/moseve.pt")
s, l = m(x["p0"], x["p1"], x["p2"])
save_file({"speed": s.contiguous(), "logits": l.contiguous()}, sys.argv[3])
"#;
    let status = std::process::Command::new(radarmoseve::python::Python::find().program)
        .arg("-c")
        .arg(script)
        .arg(&inputs)
        .arg(dir.join("out"))
        .arg(&outputs)
        .status();
    match status {
        Ok(st) if st.success() => {
            let got = common::read(&outputs);
            assert!(rel(&got["speed"], &speed) < 1e-5 && rel(&got["logits"], &logits) < 1e-5);
        }
        other => panic!("python torch.jit.load failed: {other:?}"),
    }
}

/// `export`'s overrides reach the modules and their metadata: a run exported for a radar
/// whose Doppler is horizontal (`data.doppler=horizontal`) takes v as it is, so it gives
/// on a frame what the run as trained gives on the same frame with v along the 3-D line
/// of sight (v · cos φ).
#[test]
fn export_overrides_reach_the_modules_and_their_metadata() {
    let dir = common::tmpdir("export-overrides");
    let cfg = common::make_run(&dir.join("run"));
    let radial = export(&dir.join("run"), Some(&dir.join("radial")), false, &[]).unwrap();
    let horizontal = ["data.doppler=horizontal".to_string()];
    let paths = export(&dir.join("run"), Some(&dir.join("horizontal")), false, &horizontal).unwrap();
    // Points up to about 45° above and below the horizon, where the readings differ.
    let lift = Tensor::from_slice(&[1f32, 1.0, 10.0, 1.0]);
    let p: Vec<Tensor> = (0..3).map(|i| frame(cfg.num_point, 11 + i) * &lift).collect();
    let along_sight = |x: &Tensor| {
        let xyz = x.narrow(-1, 0, 3);
        let cos = xyz.narrow(-1, 0, 2).square().sum_dim_intlist(-1, true, tch::Kind::Float).sqrt()
            / xyz.square().sum_dim_intlist(-1, true, tch::Kind::Float).sqrt();
        Tensor::cat(&[xyz, x.narrow(-1, 3, 1) * cos], -1)
    };
    let run = |path: &Path, frames: Vec<Tensor>| {
        let out = CModule::load(path).unwrap().forward_is(&frames.into_iter().map(IValue::Tensor).collect::<Vec<_>>());
        let IValue::Tuple(items) = out.unwrap() else { panic!("moseve.pt returns a pair") };
        let (IValue::Tensor(s), IValue::Tensor(l)) = (&items[0], &items[1]) else { panic!("tensors expected") };
        (s.shallow_clone(), l.shallow_clone())
    };
    let (s_h, l_h) = run(&paths[2], p.iter().map(|x| x.shallow_clone()).collect());
    let (s_r, l_r) = run(&radial[2], p.iter().map(along_sight).collect());
    assert!(rel(&s_h, &s_r) < 1e-4 && rel(&l_h, &l_r) < 1e-4, "speed {} logits {}", rel(&s_h, &s_r), rel(&l_h, &l_r));
    let (_, l_same) = run(&radial[2], p.iter().map(|x| x.shallow_clone()).collect());
    assert!(rel(&l_h, &l_same) > 1e-3, "the reading changes what the modules compute");
    if !common::python_with("torch") {
        return;
    }
    let read = "import json, sys, torch\nextra = {'radarmoseve.json': ''}\ntorch.jit.load(sys.argv[1], _extra_files=extra)\nprint(json.dumps(json.loads(extra['radarmoseve.json'])))";
    let out = Command::new(radarmoseve::python::Python::find().program)
        .args(["-c", read])
        .arg(paths.iter().find(|p| p.ends_with("stream.pt")).unwrap())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!((meta["doppler"].as_str(), &meta["overrides"]), (Some("horizontal"), &serde_json::json!(horizontal)));
}

#[test]
fn infer_covers_every_point_and_reports_frames_without_history() {
    let dir = common::tmpdir("infer");
    common::make_run(&dir.join("run"));
    let data = dir.join("data");
    let out = std::process::Command::new(common::bin())
        .args(["synth", "--frames", "60", "--seed", "2", "--out"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(out.status.success());
    let dst = dir.join("pred");
    let s = infer_moseve(&dir.join("run"), &data, &dst, FRAMES2).unwrap();
    // Frames 0–19 lack t − 10 or t − 20.
    assert_eq!((s.frames, s.predicted, s.without_history), (60, 40, 20));
    let summary = std::fs::read_to_string(dst.join("summary.csv")).unwrap();
    assert_eq!(summary.lines().count(), 61);
    assert!(summary.lines().nth(1).unwrap().contains("no history"));
    let ds = radarmoseve::data::moseve::read(&data).unwrap();
    for n in [20u32, 35, 59] {
        let text = std::fs::read_to_string(dst.join(format!("frames/{n:06}.txt"))).unwrap();
        let rows: Vec<Vec<f32>> = text
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| l.split(' ').map(|v| v.parse().unwrap()).collect())
            .collect();
        let frame = &ds.frames[&n];
        // Every input point, in input order, with a probability and a label.
        assert_eq!(rows.len(), frame.points.len(), "frame {n}");
        assert!(frame.points.len() > 64, "more points than one network input");
        for (r, p) in rows.iter().zip(&frame.points) {
            assert!((r[0] - p[0]).abs() < 1e-3 && (r[3] - p[3]).abs() < 1e-3);
            // p is printed to 4 decimals, so a label at p = 0.5000 may go either way.
            assert!((0.0..=1.0).contains(&r[4]) && (r[5] == 0.0 || r[5] == 1.0), "{r:?}");
            assert!((r[4] - 0.5).abs() < 1e-3 || (r[5] == 1.0) == (r[4] > 0.5), "{r:?}");
        }
    }
    assert!(infer_moseve(&dir.join("run"), &data, &dst, FRAMES2).is_err(), "never overwrites");
    assert!(infer_moseve(&dir.join("run"), &data, &data.join("x"), FRAMES2).is_err(), "never writes into the source");
    // Each frame's result depends on its frames and the seed alone, not on which other
    // frames the recording holds: without frames 1–3 (so 21–23 lose their history) every
    // other frame is predicted exactly as before.
    let partial = dir.join("partial");
    assert!(Command::new("cp").arg("-r").arg(&data).arg(&partial).status().unwrap().success());
    let gone = ["000001", "000002", "000003"];
    for split in ["train.txt", "val.txt", "test.txt"] {
        let list = std::fs::read_to_string(partial.join(split)).unwrap();
        let kept: String =
            list.lines().filter(|l| !gone.iter().any(|g| l.contains(g))).map(|l| format!("{l}\n")).collect();
        std::fs::write(partial.join(split), kept).unwrap();
    }
    for g in gone {
        std::fs::remove_file(partial.join(format!("points/{g}.xyz"))).unwrap();
    }
    let again = dir.join("pred2");
    let s = infer_moseve(&dir.join("run"), &partial, &again, FRAMES2).unwrap();
    assert_eq!((s.frames, s.predicted), (57, 37));
    let rows = |text: &str| -> BTreeMap<u32, String> {
        text.lines().skip(1).map(|l| (l.split(',').next().unwrap().parse().unwrap(), l.to_string())).collect()
    };
    let (whole, part) = (rows(&summary), rows(&std::fs::read_to_string(again.join("summary.csv")).unwrap()));
    for (n, line) in &whole {
        match n {
            1..=3 => assert!(!part.contains_key(n), "frame {n} was removed"),
            21..=23 => assert!(part[n].contains("no history"), "{}", part[n]),
            _ => assert_eq!(&part[n], line, "frame {n} changed when other frames were removed"),
        }
    }
    // A frame without points gives no history to itself and to the frames that need it.
    std::fs::write(data.join("points/000030.xyz"), "").unwrap();
    let empty = dir.join("pred3");
    let s = infer_moseve(&dir.join("run"), &data, &empty, FRAMES2).unwrap();
    assert_eq!((s.predicted, s.without_history), (37, 23), "frames 30, 40 and 50 lack usable history");

    // The stream predicts from 2a consecutive frames on (the empty frame 30 starts it
    // over, so frames 20–29 and 51–59 are predicted), and labels every input point from
    // the frame's one sample: a sampled point keeps its own prediction.
    let streamed = dir.join("stream");
    let s = infer_moseve(&dir.join("run"), &data, &streamed, InferMode::Stream).unwrap();
    assert_eq!((s.predicted, s.without_history), (19, 41));
    let text = std::fs::read_to_string(streamed.join("frames/000055.txt")).unwrap();
    let rows: Vec<Vec<f32>> = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split(' ').map(|v| v.parse().unwrap()).collect())
        .collect();
    let frame = &ds.frames[&55];
    assert_eq!(rows.len(), frame.points.len(), "every input point, in input order");
    for (row, p) in rows.iter().zip(&frame.points) {
        assert!((row[0] - p[0]).abs() < 1e-3 && (row[1] - p[1]).abs() < 1e-3, "{row:?} vs {p:?}");
    }
    // The networks' own probabilities for the frame's sample, from a stream of the same
    // frames: each sampled point's row carries its probability.
    let (run, cfg) = RunDir::open(&dir.join("run"), &[]).unwrap();
    let net = Deployable::from_run(&cfg, &run, cfg.model.neighbours, Device::Cpu).unwrap();
    let a = cfg.data.frame_interval as usize;
    let mut stream = radarmoseve::predict::Stream::new(&net, cfg.num_point as usize, a, Device::Cpu);
    // As infer's stream after the empty frame 30.
    let out = (31..=55).map(|n| stream.push(&ds.frames[&n])).last().unwrap();
    let sample = radarmoseve::points::tensor_to_points(&out.sample);
    for (sp, prob) in sample.iter().zip(out.moving.unwrap()) {
        let row = rows.iter().zip(&frame.points).find(|(_, p)| *p == sp).map(|(r, _)| r).unwrap();
        assert!((row[4] - prob).abs() < 1e-3, "sampled point {sp:?}: {} vs {prob}", row[4]);
    }
    assert!(!streamed.join("frames/000035.txt").exists());
}

/// `infer` with each EVE head and ego-motion the README documents (the paper's head, the
/// Doppler-fit head, and the latter with planar compensation), in both modes (the stream
/// and `--frames`) and into both outputs (a folder and a bag): every one predicts the
/// frames with history, and says a σ and a lateral speed exactly where the head has them.
#[test]
fn infer_runs_with_every_eve_head_and_ego_motion_in_both_modes_into_both_outputs() {
    let dir = common::tmpdir("infer-switches");
    let data = common::synth(&dir, 30, 4);
    let heads: [&[&str]; 4] = [
        &[],
        &["model.eve_head=doppler_fit"],
        &["model.eve_head=doppler_fit", "model.ego_motion=planar"],
        &["model.eve_head=doppler_fit", "model.mos_evidence=true", "model.mos_static_weight=true"],
    ];
    for (h, overrides) in heads.iter().enumerate() {
        let run = dir.join(format!("run{h}"));
        common::make_run_with(&run, &overrides.iter().map(|o| o.to_string()).collect::<Vec<_>>());
        let fit = !overrides.is_empty();
        for (m, mode) in [InferMode::Stream, FRAMES2].into_iter().enumerate() {
            for out in [dir.join(format!("out{h}{m}")), dir.join(format!("out{h}{m}.mcap"))] {
                let what = format!("{overrides:?}, {mode:?}, {}", out.display());
                let s = infer_moseve(&run, &data, &out, mode).unwrap_or_else(|e| panic!("{what}: {e:#}"));
                // The tiny config pairs frames a = 10 apart: frames 20–29 have t − a and t − 2a.
                assert_eq!((s.frames, s.predicted), (30, 10), "{what}");
                if out.extension().is_some() {
                    assert!(std::fs::metadata(&out).unwrap().len() > 0, "{what}");
                    continue;
                }
                let table = std::fs::read_to_string(out.join("summary.csv")).unwrap();
                let rows: Vec<Vec<&str>> = table.lines().skip(1).map(|l| l.split(',').collect()).collect();
                let ok: Vec<&Vec<&str>> = rows.iter().filter(|r| r[2] == "ok").collect();
                assert_eq!(ok.len(), 10, "{what}");
                for r in ok {
                    let (sigma, lateral, lateral_sigma) = (r[4], r[10], r[11]);
                    assert_eq!(
                        !sigma.is_empty() && !lateral.is_empty() && !lateral_sigma.is_empty(),
                        fit,
                        "{what}: {r:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn render_writes_valid_pngs_of_the_expected_size() {
    use radarmoseve::commands::render::plot::{FALSE_STATIC, MOVING};
    use radarmoseve::commands::render::{
        bev, curves, speed_plot, BevFrame, SpeedPoint, BEV_SIZE, CURVES_SIZE, PLOT_SIZE,
    };
    let dir = common::tmpdir("render");
    let frame = radarmoseve::data::Frame {
        number: 7,
        points: vec![[1.0, 10.0, 0.0, -3.0], [-4.0, 20.0, 0.5, 2.0], [3.0, 30.0, 0.0, -5.0]],
        labels: Some(vec![1, 0, 1]),
        ego_speed: Some(5.0),
    };
    let b = BevFrame {
        frame: &frame,
        moving_prob: &[0.9, 0.2, 0.1],
        compensated_v: &[0.0, 2.0, -1.0],
        predicted: 5.2,
        truth: Some(5.0),
    };
    let row = |frame, predicted, truth| SpeedPoint { frame, predicted, sigma: 0.2, truth, ransac: 1.0, category: None };
    let records: Vec<radarmoseve::run::EpochRecord> = [0.9, 0.5, 0.7]
        .iter()
        .enumerate()
        .map(|(e, mae)| {
            let r = serde_json::json!({"stage": "eve", "epoch": e, "train_loss": 3.0 - e as f64, "val_mae": mae});
            serde_json::from_value(r).unwrap()
        })
        .collect();
    let pictures = [
        ("bev.png", bev(&b, 40.0).unwrap(), BEV_SIZE),
        ("speed.png", speed_plot(&[row(1, 1.0, 1.1), row(2, 2.0, 2.1)], "speed").unwrap(), PLOT_SIZE),
        ("curves.png", curves(&records, [Some(2), None]).unwrap(), CURVES_SIZE),
    ];
    for (name, picture, (w, h)) in pictures {
        let path = dir.join(name);
        picture.save(&path).unwrap();
        let img = image::open(&path).unwrap_or_else(|e| panic!("{name} is not a valid PNG: {e}")).to_rgb8();
        assert_eq!((img.width(), img.height()), (w, h), "{name}");
        if name == "bev.png" {
            // The found moving point is drawn in the paper's red; the missed one in blue.
            let (moving, missed) = ([MOVING.0, MOVING.1, MOVING.2], [FALSE_STATIC.0, FALSE_STATIC.1, FALSE_STATIC.2]);
            assert!(img.pixels().any(|p| p.0 == moving), "no moving-found pixels");
            assert!(img.pixels().any(|p| p.0 == missed), "no moving-missed pixels");
        }
    }
}

/// Export assembles moseve.pt with Python: a `torch.py` planted in the output folder or the
/// working folder must not run.
#[test]
fn export_runs_no_python_module_from_the_output_or_working_folder() {
    let dir = common::tmpdir("export-planted");
    common::make_run(&dir.join("run"));
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let marker = dir.join("planted-ran");
    let plant = format!("open({:?}, 'w').write('ran')\n", marker.display().to_string());
    std::fs::write(out.join("torch.py"), &plant).unwrap();
    std::fs::write(dir.join("torch.py"), &plant).unwrap();
    let o = std::process::Command::new(common::bin())
        .current_dir(&dir)
        .args(["export", "--run", "run", "--out", "out"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!marker.exists(), "a planted module ran");
    assert!(out.join("moseve.pt").exists());
}

/// An export that fails part of the way (a full disk at its third file, a file size limit
/// inside libtorch's serialisation, or a full disk at its fifth file when it replaces an
/// earlier export) is an error, not an abort, and leaves the output folder as it was, and
/// no temporary beside it.
#[test]
fn export_is_all_or_nothing() {
    let dir = common::tmpdir("export-atomic");
    common::make_run(&dir.join("run"));
    let out = dir.join("out");
    let command = |extra: &[&str]| {
        let mut c = std::process::Command::new(common::bin());
        c.args(["export", "--run"]).arg(dir.join("run")).arg("--out").arg(&out).args(extra);
        c
    };
    let export = |extra: &[&str], fail: Option<&str>| {
        let mut c = command(extra);
        if let Some(n) = fail {
            c.env("RADARMOSEVE_FAIL_WRITE", n);
        }
        c.output().unwrap()
    };
    let siblings = || -> Vec<String> {
        std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect()
    };
    if common::fault_hook() {
        let o = export(&[], Some("3"));
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && e.contains("injected failure") && e.contains("nothing there was changed"),
            "{e}"
        );
        assert!(!out.exists(), "a failed export left {:?}", siblings());
        assert!(siblings().iter().all(|n| !n.starts_with("out.")), "{:?}", siblings());
    }
    // A real failed write inside libtorch's serialisation: files limited to 1 MiB, as a
    // full disk would stop them (libtorch's own file writer aborted the process here).
    if common::shim_built(
        radarmoseve::commands::export::SAVES_IN_MEMORY,
        "in-memory TorchScript saving (ffi/module.cpp)",
    ) {
        let mut c = command(&[]);
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(&mut c, || {
                // Ignored, so that a write past the limit fails with EFBIG instead of killing.
                libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
                let limit = libc::rlimit { rlim_cur: 1 << 20, rlim_max: 1 << 20 };
                if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            })
        };
        let o = c.output().unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{e}");
        assert!(e.contains("File too large") && e.contains("nothing there was changed"), "{e}");
        assert!(!out.exists() && siblings().iter().all(|n| !n.starts_with("out.")), "{:?}", siblings());
    }
    let o = export(&[], None);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let files = |d: &Path| -> BTreeMap<String, Vec<u8>> {
        std::fs::read_dir(d)
            .unwrap()
            .flatten()
            .map(|e| (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).unwrap()))
            .collect()
    };
    let before = files(&out);
    assert_eq!(before.len(), 11, "{:?}", before.keys());
    let o = export(&["--force"], Some("5"));
    assert!(!o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(files(&out) == before, "a failed --force export changed the folder");
    let o = export(&["--force"], None);
    assert!(o.status.success() && std::fs::read(out.join("notes.txt")).unwrap() == b"mine");
}

/// `render` never replaces pictures without --force, and fails before creating a folder.
#[test]
fn render_keeps_existing_pictures_without_force() {
    let dir = common::tmpdir("render-force");
    let data = dir.join("data");
    let o = std::process::Command::new(common::bin())
        .args(["synth", "--frames", "60", "--seed", "2", "--out"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(o.status.success());
    common::make_run(&dir.join("run"));
    let render = |extra: &[&str]| {
        std::process::Command::new(common::bin())
            .args(["render", "--run"])
            .arg(dir.join("run"))
            .args(["--frames", "40", "--out"])
            .arg(dir.join("pics"))
            .args(extra)
            .arg(format!("data_path={}", data.display()))
            .output()
            .unwrap()
    };
    let mine = dir.join("pics/bev_000040.png");
    std::fs::create_dir_all(mine.parent().unwrap()).unwrap();
    std::fs::write(&mine, b"the user's own file").unwrap();
    let o = render(&[]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("bev_000040.png exists") && e.contains("--force"), "{e}");
    assert_eq!(std::fs::read(&mine).unwrap(), b"the user's own file");
    let o = render(&["--force"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_ne!(std::fs::read(&mine).unwrap(), b"the user's own file");
    std::fs::remove_dir_all(dir.join("pics")).unwrap();
    let render_frame = |frame: &str| {
        std::process::Command::new(common::bin())
            .args(["render", "--run"])
            .arg(dir.join("run"))
            .args(["--frames", frame, "--out"])
            .arg(dir.join("pics"))
            .arg(format!("data_path={}", data.display()))
            .output()
            .unwrap()
    };
    if common::fault_hook() {
        // A full disk at the second picture: the first one this render added is removed, so
        // that a rerun needs no --force.
        let o = std::process::Command::new(common::bin())
            .args(["render", "--run"])
            .arg(dir.join("run"))
            .args(["--frames", "40,45", "--out"])
            .arg(dir.join("pics"))
            .arg(format!("data_path={}", data.display()))
            .env("RADARMOSEVE_FAIL_WRITE", "2")
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && e.contains("injected failure"), "{e}");
        let left: Vec<_> =
            std::fs::read_dir(dir.join("pics")).map_or(vec![], |d| d.flatten().map(|e| e.path()).collect());
        assert!(left.is_empty(), "pictures left after a failed render: {left:?}");
    }
    let o = render(&[]);
    assert!(o.status.success(), "the rerun needs no --force: {}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_dir_all(dir.join("pics")).unwrap();
    let o = render_frame("99999");
    assert!(!o.status.success() && !dir.join("pics").exists(), "a failed render leaves no folder");
    // Frame 10 exists but has no frames t-10 and t-20 before it.
    let o = render_frame("10");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("frame 10 has no history") && !e.contains("4294967295"), "{e}");
}

/// The stream's per-frame halves give what the three-frame path gives on the same samples,
/// with each frame encoded once per network; so do the exported streaming pieces, run
/// with the glue the README gives.
#[test]
fn the_stream_equals_the_three_frame_path() {
    stream_equals_the_three_frame_path("stream", &[]);
}

/// The same with the Doppler-fit head, whose frame levels carry the frame itself to the
/// fit; its σ comes through the stream and the exported decoder as well, and MOS takes
/// frames compensated with its planar velocity (`model.ego_motion=planar`), with the
/// ego-motion's evidence, the points' support (`model.mos_support`, computed inside the
/// export) and the residual head (`model.mos_head=residual`), whose frame levels carry the
/// threshold's margin to the decoder and which, untrained, is the threshold on |v'| that
/// calls unsupported points static.
#[test]
fn the_doppler_fit_head_streams_and_exports_as_the_three_frame_path() {
    let planar = [
        "model.eve_head=doppler_fit".into(),
        "model.ego_motion=planar".into(),
        "model.mos_evidence=true".into(),
        "model.mos_head=residual".into(),
        "model.mos_support=true".into(),
    ];
    stream_equals_the_three_frame_path("stream-fit", &planar);
}

fn stream_equals_the_three_frame_path(name: &str, overrides: &[String]) {
    use radarmoseve::data::synth::{generate, Difficulty, Preset, SynthParams};
    use radarmoseve::model::EveOutput;
    use radarmoseve::predict::Stream;
    let dir = common::tmpdir(name);
    let cfg = common::make_run_with(&dir.join("run"), overrides);
    let fit = !overrides.is_empty();
    let run = RunDir { root: dir.join("run") };
    let deployable =
        || Deployable::from_run(&cfg, &run, radarmoseve::neighbours::NeighbourBackend::Torch, Device::Cpu).unwrap();
    // σ's calibration scale is a buffer of the checkpoint: set to 3 there, it must reach
    // the deployed models and the export.
    let unscaled = fit.then(|| {
        let before = deployable();
        let m = radarmoseve::model::Model::new(radarmoseve::task::Task::Eve, &cfg.net(), Device::Cpu);
        radarmoseve::weights::load(&m.vs, &run.best(radarmoseve::task::Task::Eve)).unwrap();
        assert!(m.set_sigma_scale(3.0), "the Doppler-fit head has a σ scale");
        radarmoseve::weights::save(&m.vs, &run.best(radarmoseve::task::Task::Eve)).unwrap();
        before
    });
    let d = deployable();
    let mut frames = generate(&SynthParams::new(Preset::Road, Difficulty::Hard, 9, 3)).frames;
    let a = 2;
    // Frames 4 and 6, a apart, cut below num_point: their samples hold every point.
    for t in [4, 6] {
        let n = cfg.num_point as usize / 2;
        frames[t].points.truncate(n);
        frames[t].labels.iter_mut().for_each(|l| l.truncate(n));
    }
    let mut stream = Stream::new(&d, cfg.num_point as usize, a, Device::Cpu);
    let samples: Vec<Tensor> = frames.iter().map(|f| stream.sample(f)).collect();
    export(&dir.join("run"), Some(&dir.join("out")), false, &[]).unwrap();
    let piece = |name: &str| CModule::load(dir.join("out").join(format!("stream_{name}.pt"))).unwrap();
    let (eve_enc, eve_dec, mos_enc, mos_dec) =
        (piece("eve_encode"), piece("eve_decode"), piece("mos_encode"), piece("mos_decode"));
    let (mut eve_levels, mut mos_levels): (Vec<Tensor>, Vec<Option<Tensor>>) = (Vec::new(), Vec::new());
    let mut streamed = Vec::new();
    // The points above the threshold in the frames compared, those of them without
    // support (none would compare nothing), and those whose support is in their frame but
    // not in its sample (none would not show that the support comes from the frame).
    let (mut above, mut alone, mut beyond) = (0, 0, 0);
    let whole: Vec<Tensor> = frames
        .iter()
        .map(|f| radarmoseve::egomotion::to_xy_plane(&radarmoseve::points::points_to_tensor(&f.points)).unsqueeze(0))
        .collect();
    // Where a frame has at most num_point points its sample holds every one of them, and
    // the three-frame path, whose support comes from its inputs, is the stream.
    let whole_in_sample = |t: usize| [t, t - a].iter().all(|&i| frames[i].points.len() <= cfg.num_point as usize);
    assert!(samples[4].equal(&stream.sample(&frames[4])), "one deterministic sample a frame");
    for (t, f) in frames.iter().enumerate() {
        let out = stream.push(f);
        streamed.push((out.sigma, out.lateral, out.lateral_sigma, out.logits.as_ref().map(|l| l.shallow_clone())));
        assert!(out.sample.equal(&samples[t].squeeze_dim(0)));
        assert_eq!((out.speed.is_some(), out.moving.is_some()), (t >= a, t >= 2 * a), "frame {t}");
        assert!(stream.held().len() <= a && stream.held().last() == Some(&(t as u32)));
        if t < 2 * a {
            continue;
        }
        let (speed, logits) = tch::no_grad(|| d.forward(&samples[t], &samples[t - a], &samples[t - 2 * a]));
        if fit {
            // MOS's input is the frame compensated with the head's planar velocity, here by
            // hand over the points: v' = v + v_f · y / |xy| + v_l · x / |xy|.
            let x = radarmoseve::egomotion::to_xy_plane(&samples[t]);
            let eve = tch::no_grad(|| d.eve(&x, &radarmoseve::egomotion::to_xy_plane(&samples[t - a])));
            let e = EveOutput::of(&eve).row(0);
            let (forward, lateral) = (e.speed, e.lateral.expect("the Doppler-fit head's lateral speed"));
            assert!(lateral.abs() > 1e-4, "frame {t}: a lateral speed to compensate ({lateral})");
            let points = Vec::<f32>::try_from(x.reshape([-1])).unwrap();
            let by_hand: Vec<f32> = points
                .chunks(4)
                .map(|p| {
                    let xy = p[0].hypot(p[1]).max(1e-6);
                    p[3] + forward * p[1] / xy + lateral * p[0] / xy
                })
                .collect();
            let compensated = d.mos_input(&x, &EveOutput::of(&eve), &whole[t]).narrow(-1, 0, 4);
            let got = compensated.select(-1, 3).reshape([-1]);
            let by_hand = Tensor::from_slice(&by_hand);
            assert!(rel(&got, &by_hand) < 1e-5, "frame {t}: planar compensation");
            // Untrained, the residual head calls moving exactly the points the threshold
            // does that have support.
            // Support from every point of the frame, compensated alike.
            let support = cfg.baselines.support();
            let frame = radarmoseve::egomotion::compensate_planar(&whole[t], &EveOutput::of(&eve).velocity());
            let threshold = got.abs().gt(cfg.baselines.mos_threshold);
            let supported = support.of(&compensated, &frame).reshape([-1]);
            let want = threshold.logical_and(&supported).to_kind(tch::Kind::Int64);
            // The three-frame path given the whole frames.
            let x1 = radarmoseve::egomotion::to_xy_plane(&samples[t - a]);
            let e1 = tch::no_grad(|| d.eve(&x1, &radarmoseve::egomotion::to_xy_plane(&samples[t - 2 * a])));
            let by_frames = tch::no_grad(|| {
                d.mos(
                    &d.mos_input(&x, &EveOutput::of(&eve), &whole[t]),
                    &d.mos_input(&x1, &EveOutput::of(&e1), &whole[t - a]),
                )
            });
            let calls = by_frames.argmax(-1, false).reshape([-1]);
            assert!(calls.equal(&want), "frame {t}: the untrained residual head is the supported threshold");
            assert!(rel(out.logits.as_ref().unwrap(), &by_frames) < 1e-5, "frame {t}: the stream's logits");
            above += threshold.sum(tch::Kind::Int64).int64_value(&[]);
            alone += threshold.logical_and(&supported.logical_not()).sum(tch::Kind::Int64).int64_value(&[]);
            // Every point of the frame, sampled or not, is the supported threshold's call at
            // its own v': the stream swaps its nearest sampled point's threshold for its own.
            let all =
                support.of(&frame, &frame).logical_and(&frame.select(-1, 3).abs().gt(cfg.baselines.mos_threshold));
            let streamed_all = Tensor::from_slice(out.frame_moving.as_ref().unwrap()).gt(0.5);
            assert!(streamed_all.equal(&all.reshape([-1])), "frame {t}: every point's own supported threshold");
            let in_sample = support.of(&compensated, &compensated).reshape([-1]);
            beyond += supported.logical_and(&in_sample.logical_not()).sum(tch::Kind::Int64).int64_value(&[]);
            // Both σs at three times the unscaled model's (a frame that fell back keeps its own).
            let u = EveOutput::of(&tch::no_grad(|| unscaled.as_ref().unwrap().eve(&x, &x1))).row(0);
            let fallback = radarmoseve::egomotion::FALLBACK_SIGMA as f32;
            for (s, s1) in [(e.sigma, u.sigma), (e.lateral_sigma, u.lateral_sigma)] {
                let (s, s1) = (s.unwrap(), s1.unwrap());
                let want = if s1 >= fallback { s1 } else { 3.0 * s1 };
                assert!((s - want).abs() <= 1e-4 * want, "frame {t}: σ {s} against 3 × {s1}");
            }
        }
        let got_speed = Tensor::from_slice(&[out.speed.unwrap()]).view([1, 1]);
        assert!(rel(&got_speed, &speed) < 1e-5, "frame {t}: speed {got_speed} vs {speed}");
        assert_eq!(out.sigma.is_some_and(|s| s > 0.0), fit, "frame {t}: a σ exactly with the Doppler-fit head");
        if !fit || whole_in_sample(t) {
            assert!(rel(out.logits.as_ref().unwrap(), &logits) < 1e-5, "frame {t}: logits");
        }
        assert_eq!(out.moving.as_ref().unwrap().len(), cfg.num_point as usize);
    }
    assert!(!fit || (above > 0 && alone > 0), "some point above the threshold ({above}), some of them alone ({alone})");
    assert!(!fit || beyond > 0, "some point supported only by points its sample left out");
    assert!(!fit || (2 * a..frames.len()).any(whole_in_sample), "some frame pair whose samples hold every point");
    // The exported pieces, one frame at a time.
    for (t, p) in samples.iter().enumerate() {
        eve_levels.push(eve_enc.forward_ts(&[p]).unwrap());
        let speed = (t >= a).then(|| eve_dec.forward_ts(&[&eve_levels[t], &eve_levels[t - a]]).unwrap());
        let raw = radarmoseve::points::points_to_tensor(&frames[t].points).unsqueeze(0);
        mos_levels.push(speed.as_ref().map(|s| mos_enc.forward_ts(&[p, s, &raw]).unwrap()));
        if t < 2 * a {
            continue;
        }
        let cur = mos_levels[t].as_ref().unwrap();
        let logits = mos_dec.forward_ts(&[cur, mos_levels[t - a].as_ref().unwrap()]).unwrap();
        let (s, _) = tch::no_grad(|| d.forward(&samples[t], &samples[t - a], &samples[t - 2 * a]));
        let exported = EveOutput::of(speed.as_ref().unwrap());
        let (sigma, lateral, lateral_sigma, streamed_logits) = &streamed[t];
        assert!(rel(&exported.forward, &s) < 1e-5, "exported pieces, frame {t}: speed");
        assert!(
            rel(&logits, streamed_logits.as_ref().unwrap()) < 1e-5,
            "exported pieces, frame {t}: the stream's logits"
        );
        // The exported decoder's σ, lateral speed and its σ are the stream's.
        let e = exported.row(0);
        let close = |a: Option<f32>, b: Option<f32>| match (a, b) {
            (Some(a), Some(b)) => (a - b).abs() <= 1e-5 * b.abs().max(1.0),
            (a, b) => a.is_none() && b.is_none(),
        };
        let (sigma, lateral, lateral_sigma) = (*sigma, *lateral, *lateral_sigma);
        assert!(close(e.sigma, sigma) && close(e.lateral, lateral), "frame {t}: exported σ and lateral");
        assert!(close(e.lateral_sigma, lateral_sigma), "frame {t}: exported lateral σ");
        assert_eq!(e.lateral_sigma.is_some(), fit, "frame {t}: a lateral σ exactly with the Doppler-fit head");
    }
    // A frame without points starts the stream over.
    let empty = radarmoseve::data::Frame { number: 99, points: vec![], labels: None, ego_speed: None };
    assert!(stream.push(&empty).speed.is_none() && stream.held().is_empty());
    assert!(stream.push(&frames[0]).speed.is_none());
}

/// Runs `stream.pt` from plain Python over the frames `numbers` of the RadarMOSEVE folder
/// `data`, in order: per frame (speed, σ, probabilities), with the file's metadata first.
const STREAM_PY: &str = r#"
import json, sys, time, torch
extra = {"radarmoseve.json": ""}
m = torch.jit.load(sys.argv[1], _extra_files=extra)
out, t0 = [], time.perf_counter()
for n in json.loads(sys.argv[3]):
    rows = [list(map(float, l.split()[:4])) for l in open(f"{sys.argv[2]}/points/{n:06d}.xyz")]
    speed, sigma, prob = m(torch.tensor(rows, dtype=torch.float32))
    finite = lambda v: None if v != v else v  # JSON has no NaN
    out.append([n, finite(speed.item()), finite(sigma.item()), [finite(p) for p in prob.tolist()]])
fps = len(out) / (time.perf_counter() - t0)
print(json.dumps({"meta": json.loads(extra["radarmoseve.json"]), "frames": out, "fps": fps}))
"#;

/// `stream.pt` is the module a robot loads: raw frames of any size in, the same speeds and
/// per-point probabilities out as `infer`'s stream on the same frames, with nothing but
/// torch. Frames 24 and 33 are cut below num_point (64), so that it repeats points.
#[test]
fn stream_pt_runs_from_plain_python_on_frames_of_any_size_and_equals_infer() {
    stream_pt_equals_infer("stream-pt", &[]);
}

/// The same with the learned selection (`model.eve_estimate=selection`), traced into
/// `stream_select.pt` at num_point points and run on whole frames of every size. Its
/// scorer here prefers the largest set: on road frames, where the world is the largest,
/// the speed is the geometry's, not the untrained network's.
#[test]
fn the_selection_runs_inside_stream_pt_on_whole_frames_and_equals_infer() {
    stream_pt_equals_infer("stream-pt-select", &["model.eve_estimate=selection".into()]);
}

/// The same with MOS taking the ego-motion's evidence (`model.mos_evidence`), computed
/// inside the traced MOS piece from the estimate's σs, with the threshold's margin
/// (`model.mos_head=residual`) and the points' support from every point of the frame
/// (`model.mos_support`), and the Doppler-fit head's static weights
/// (`model.mos_static_weight`), which the EVE piece hands the MOS piece with its estimate;
/// and v read as horizontal (`data.doppler=horizontal`), which every traced piece takes as
/// it is.
#[test]
fn the_mos_evidence_and_static_weights_run_inside_stream_pt_and_equal_infer() {
    stream_pt_equals_infer(
        "stream-pt-evidence",
        &[
            "model.eve_head=doppler_fit".into(),
            "model.mos_evidence=true".into(),
            "model.mos_static_weight=true".into(),
            "model.mos_head=residual".into(),
            "model.mos_support=true".into(),
            "data.doppler=horizontal".into(),
        ],
    );
}

fn stream_pt_equals_infer(name: &str, overrides: &[String]) {
    if !common::python_with("torch") {
        return;
    }
    let dir = common::tmpdir(name);
    let cfg = common::make_run_with(&dir.join("run"), overrides);
    let selects = cfg.model.eve_estimate == radarmoseve::config::EveEstimate::Selection;
    if selects {
        common::write_selector(&dir.join("run"), &cfg);
    }
    let data = common::synth(&dir, 40, 9);
    for n in [24, 33] {
        let path = data.join(format!("points/{n:06}.xyz"));
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, text.lines().take(20).map(|l| format!("{l}\n")).collect::<String>()).unwrap();
    }
    let paths = export(&dir.join("run"), Some(&dir.join("out")), false, &[]).unwrap();
    let stream_pt = paths.iter().find(|p| p.ends_with("stream.pt")).unwrap();
    // The exported graphs search neighbours with libtorch ops: infer does too here.
    let read = radarmoseve::data::source::ReadOptions::default();
    let input = Input { path: &data, format: radarmoseve::data::source::SourceFormat::Moseve, read: &read };
    let inferred = dir.join("inferred");
    let overrides = ["model.neighbours=torch".to_string()];
    radarmoseve::commands::infer::infer(&dir.join("run"), &input, &inferred, InferMode::Stream, LIMITS, &overrides)
        .unwrap();

    let numbers: Vec<u32> = (0..40).collect();
    let out = Command::new(radarmoseve::python::Python::find().program)
        .args(["-c", STREAM_PY])
        .arg(stream_pt)
        .arg(&data)
        .arg(serde_json::to_string(&numbers).unwrap())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let meta = &got["meta"];
    assert_eq!((meta["num_point"].as_i64(), meta["frame_interval"].as_u64()), (Some(cfg.num_point), Some(10)));
    assert_eq!(meta["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(meta["doppler"], serde_json::to_value(cfg.data.doppler).unwrap());
    let config = RunDir { root: dir.join("run") }.config_path();
    assert_eq!(meta["config_hash"].as_str(), Some(radarmoseve::fsutil::content_hash(&config).unwrap().as_str()));
    println!("stream.pt from Python: {:.1} frames/s", got["fps"].as_f64().unwrap());

    let summary = std::fs::read_to_string(inferred.join("summary.csv")).unwrap();
    let (mut compared, mut geometric) = (0, 0);
    for (row, frame) in summary.lines().skip(1).zip(got["frames"].as_array().unwrap()) {
        let cols: Vec<&str> = row.split(',').collect();
        let n: u32 = cols[0].parse().unwrap();
        assert_eq!(frame[0].as_u64(), Some(n as u64));
        let probs: Vec<f64> = frame[3].as_array().unwrap().iter().map(|p| p.as_f64().unwrap_or(f64::NAN)).collect();
        if cols[2] != "ok" {
            assert!(probs.iter().all(|p| p.is_nan()), "frame {n}: no history, no probabilities");
            continue;
        }
        let speed = frame[1].as_f64().unwrap();
        assert!((speed - cols[3].parse::<f64>().unwrap()).abs() < 1e-4, "frame {n}: {speed} vs {}", cols[3]);
        geometric += ((speed - cols[9].parse::<f64>().unwrap()).abs() < 0.3) as usize;
        let text = std::fs::read_to_string(inferred.join(format!("frames/{n:06}.txt"))).unwrap();
        let rows: Vec<f64> = text
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| l.split(' ').nth(4).unwrap().parse().unwrap())
            .collect();
        assert_eq!(rows.len(), probs.len(), "frame {n}: a probability for every input point");
        for (a, b) in rows.iter().zip(&probs) {
            assert!((a - b).abs() < 1.5e-4, "frame {n}: infer {a} vs stream.pt {b}");
        }
        compared += 1;
    }
    // Frames 20–39 have two frames of history, but the cut frames 24 and 33 have fewer
    // points than num_point; they are predicted too (resampled with repeats).
    assert_eq!(compared, 20, "{summary}");
    if selects {
        assert!(geometric >= 18, "{geometric} of 20 frames within 0.3 m/s of the true speed: {summary}");
    } else if cfg.model.eve_head == radarmoseve::config::EveHead::Regress {
        assert!(geometric <= 5, "the untrained network is not the geometry: {geometric} of 20 frames");
    }

    // The same module from Rust through tch: the same speeds, frame by frame.
    let module = CModule::load(stream_pt).unwrap();
    let ds = radarmoseve::data::moseve::read(&data).unwrap();
    for frame in got["frames"].as_array().unwrap() {
        let n = frame[0].as_u64().unwrap() as u32;
        let points = radarmoseve::points::points_to_tensor(&ds.frames[&n].points);
        let out = module.forward_is(&[IValue::Tensor(points)]).unwrap();
        let IValue::Tuple(parts) = out else { panic!("stream.pt returns a tuple") };
        let IValue::Tensor(speed) = &parts[0] else { panic!("the speed is a tensor") };
        match frame[1].as_f64() {
            Some(want) => assert!((speed.double_value(&[0]) - want).abs() < 1e-5, "frame {n}"),
            None => assert!(speed.double_value(&[0]).is_nan(), "frame {n}: no history yet"),
        }
    }
}

/// Progress bars draw on a terminal only: export under a pseudo-terminal shows its bar; on a
/// pipe (a CI log) nothing of it, just the files written.
#[test]
fn progress_bars_draw_on_a_terminal_and_stay_off_logs() {
    let Some(script) = ["/usr/bin/script", "/bin/script"].into_iter().find(|p| Path::new(p).exists()) else {
        return common::skip("no `script` (util-linux) to run a command under a pseudo-terminal");
    };
    let dir = common::tmpdir("export-progress");
    common::make_run(&dir.join("run"));
    let export = |out: &str| {
        format!(
            "{} export --run {} --out {}",
            common::bin().display(),
            dir.join("run").display(),
            dir.join(out).display()
        )
    };
    let on_pipe = std::process::Command::new("sh").arg("-c").arg(export("piped")).output().unwrap();
    assert!(on_pipe.status.success(), "{}", String::from_utf8_lossy(&on_pipe.stderr));
    let text = format!("{}{}", String::from_utf8_lossy(&on_pipe.stdout), String::from_utf8_lossy(&on_pipe.stderr));
    assert!(text.contains("wrote") && !text.contains("export [") && !text.contains("steps"), "{text}");
    let on_tty = std::process::Command::new(script).args(["-qec", &export("tty"), "/dev/null"]).output().unwrap();
    let text = String::from_utf8_lossy(&on_tty.stdout);
    assert!(on_tty.status.success() && text.contains("export [") && text.contains("/10 steps"), "{text}");
}
