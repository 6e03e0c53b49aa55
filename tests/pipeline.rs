//! CI smoke training: the whole pipeline (train-eve, compensate, train-mos, evaluate) on a
//! tiny synthetic dataset with a tiny model, through the real binary.

mod common;

use protobuf::Message;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const EVE_EPOCHS: usize = 4;
const MOS_EPOCHS: usize = 3;

fn dataset(dir: &Path) -> PathBuf {
    common::synth(dir, 400, 9)
}

/// The hard setting, in blocks of 50 frames; at seed 4 the test split holds frames of all
/// three categories (35 normal, 8 sparse, 7 moving-dominated).
fn hard_dataset(dir: &Path) -> PathBuf {
    common::synth_with(dir, 400, 4, &["--difficulty", "hard", "--set", "block_frames=50"])
}

fn args(data: &Path, out: &Path) -> Vec<String> {
    vec![
        "--config".into(),
        concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.yaml").into(),
        format!("data_path={}", data.display()),
        format!("train.out_dir={}", out.display()),
        format!("eve.epoch={EVE_EPOCHS}"),
        format!("mos.epoch={MOS_EPOCHS}"),
        "step_size=2".into(),
    ]
}

fn run(cmd: &str, args: &[String]) -> String {
    let out = Command::new(common::bin()).arg(cmd).args(args).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{cmd} failed:\n{text}");
    text
}

fn metrics(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Scalars of every TensorBoard event file under `dir`: tag → values by step.
/// Every summary value of the event files in `dir`, by tag, with its step.
fn tensorboard_values(dir: &Path) -> BTreeMap<String, Vec<(i64, tensorboard_proto::summary::Summary_Value)>> {
    let mut out: BTreeMap<String, Vec<_>> = BTreeMap::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let bytes = std::fs::read(entry.unwrap().path()).unwrap();
        let mut pos = 0;
        // TFRecord: u64 length, u32 crc, payload, u32 crc.
        while pos + 12 <= bytes.len() {
            let len = u64::from_le_bytes(bytes[pos..pos + 8].try_into().unwrap()) as usize;
            let payload = &bytes[pos + 12..pos + 12 + len];
            pos += 12 + len + 4;
            let event = tensorboard_proto::event::Event::parse_from_bytes(payload).unwrap();
            if event.has_summary() {
                for v in event.get_summary().get_value() {
                    out.entry(v.get_tag().to_string()).or_default().push((event.get_step(), v.clone()));
                }
            }
        }
    }
    out
}

fn tensorboard_scalars(dir: &Path) -> BTreeMap<String, Vec<(i64, f32)>> {
    tensorboard_values(dir)
        .into_iter()
        .map(|(tag, vs)| (tag, vs.into_iter().map(|(step, v)| (step, v.get_simple_value())).collect()))
        .collect()
}

#[test]
fn smoke_pipeline_trains_logs_and_evaluates() {
    let dir = common::tmpdir("smoke");
    let data = hard_dataset(&dir);
    let a = args(&data, &dir.join("runs"));
    let log = run("pipeline", &a);
    let run_dir = dir.join("runs/tiny");
    for f in [
        "config.yaml",
        "eve/best.safetensors",
        "eve/last.safetensors",
        "eve/optimizer.safetensors",
        "mos/best.safetensors",
        "mos/last.safetensors",
        "velocity_pred/predictions.csv",
        "metrics.jsonl",
        "results.json",
        "results.md",
    ] {
        assert!(run_dir.join(f).exists(), "missing {f}\n{log}");
    }
    assert!(std::fs::read_dir(run_dir.join("velocity_pred")).unwrap().count() > 50);
    let done = log.lines().find(|l| l.starts_with("pipeline finished in")).unwrap_or_else(|| panic!("{log}"));
    for part in ["(EVE training ", ", velocity pass ", ", MOS training ", ", evaluation "] {
        assert!(done.contains(part), "the time of each stage: {done}");
    }
    assert!(
        log.contains("| RANSAC, paper protocol (Kellner 2013) |")
            && log.contains("| RANSAC, full frame |")
            && log.contains("| RadarMOSEVE (learned) |"),
        "{log}"
    );

    // The tables per category cover the evaluated frames, each with every method.
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("results.json")).unwrap()).unwrap();
    let cats = results["categories"].as_array().unwrap();
    assert!(cats.len() >= 2, "{}", results["categories"]);
    let sum = |key: &str| cats.iter().map(|c| c[key].as_u64().unwrap()).sum::<u64>();
    assert_eq!(sum("eve_pairs"), results["eve_pairs"].as_u64().unwrap());
    assert_eq!(sum("mos_pairs"), results["mos_pairs"].as_u64().unwrap());
    for c in cats {
        assert_eq!(c["eve"].as_array().unwrap().len(), results["eve"].as_array().unwrap().len());
        assert!(log.contains(&format!("## {} frames", c["category"].as_str().unwrap())), "{log}");
    }

    // One metrics line per epoch per stage, every loss finite, and the losses fall.
    let m = metrics(&run_dir);
    let stage = |s: &str| m.iter().filter(|r| r["stage"] == s).collect::<Vec<_>>();
    let (eve, mos) = (stage("eve"), stage("mos"));
    assert_eq!((eve.len(), mos.len()), (EVE_EPOCHS, MOS_EPOCHS));
    for (rows, name) in [(&eve, "eve"), (&mos, "mos")] {
        let losses: Vec<f64> = rows.iter().map(|r| r["train_loss"].as_f64().unwrap()).collect();
        assert!(losses.iter().all(|l| l.is_finite()), "{name}: {losses:?}");
        assert!(losses.last().unwrap() < losses.first().unwrap(), "{name}: loss does not fall: {losses:?}");
        for (i, r) in rows.iter().enumerate() {
            // Counted from 1, as the console counts them.
            assert_eq!(r["epoch"].as_i64(), Some(i as i64 + 1));
            for key in ["lr", "bn_momentum", "epoch_time_s", "data_wait_s", "val_time_s"] {
                assert!(r[key].is_number(), "{name} epoch {i} lacks {key}");
            }
            // The parts of an epoch's time fit inside it.
            let part = |k: &str| r[k].as_f64().unwrap();
            assert!(part("data_wait_s") + part("val_time_s") <= part("epoch_time_s"), "{name} epoch {i}: {r}");
        }
    }
    assert!(eve[0]["val_mae"].is_number() && mos[0]["val_miou"].is_number());

    // TensorBoard holds the same scalars, one per epoch.
    let tb = tensorboard_scalars(&run_dir.join("tb"));
    for tag in ["eve/train_loss", "eve/val_mae", "eve/lr", "mos/train_loss", "mos/val_miou", "mos/bn_momentum"] {
        let values = tb.get(tag).unwrap_or_else(|| panic!("no {tag} in {:?}", tb.keys()));
        let want = if tag.starts_with("eve") { EVE_EPOCHS } else { MOS_EPOCHS };
        assert_eq!(values.iter().map(|v| v.0).collect::<Vec<_>>(), (1..=want as i64).collect::<Vec<_>>(), "{tag}");
    }
    let first_loss = eve[0]["train_loss"].as_f64().unwrap() as f32;
    assert!((tb["eve/train_loss"][0].1 - first_loss).abs() < 1e-4);
    // Per step, as Lightning logs: one loss and learning rate per batch, steps counted
    // over the stage, the epoch's loss the mean of its steps.
    let steps = &tb["eve/step/train_loss"];
    assert_eq!(steps.len() % EVE_EPOCHS, 0);
    let per_epoch = steps.len() / EVE_EPOCHS;
    assert_eq!(steps.iter().map(|s| s.0).collect::<Vec<_>>(), (0..steps.len() as i64).collect::<Vec<_>>());
    let mean = steps[..per_epoch].iter().map(|s| s.1 as f64).sum::<f64>() / per_epoch as f64;
    assert!((mean as f32 - first_loss).abs() < 1e-3, "{mean} vs {first_loss}");
    assert_eq!(tb["mos/step/lr"].len(), tb["mos/step/train_loss"].len());
    // The test tables as scalars: the learned EVE's MAE is the mean error of the test
    // frames' predictions that the velocity pass wrote (4 decimals each), and results.json
    // says the same.
    let learned = results["eve"][0]["method"].as_str().unwrap();
    let mae = tb[&format!("test/eve/{learned}/mae")][0].1 as f64;
    let csv = std::fs::read_to_string(run_dir.join("velocity_pred/predictions.csv")).unwrap();
    let errors: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|c| c[1] == "test")
        .map(|c| (c[3].parse::<f64>().unwrap() - c[4].parse::<f64>().unwrap()).abs())
        .collect();
    let from_predictions = errors.iter().sum::<f64>() / errors.len() as f64;
    assert!((mae - from_predictions).abs() < 2e-4, "TensorBoard's test MAE {mae} against {from_predictions}");
    assert!((mae - results["eve"][0]["mae"].as_f64().unwrap()).abs() < 1e-5);
    // The config as hyperparameters and as text.
    let all = tensorboard_values(&run_dir.join("tb"));
    let plugin = |tag: &str| all[tag][0].1.get_metadata().get_plugin_data().get_plugin_name().to_string();
    assert_eq!(plugin("_hparams_/session_start_info"), "hparams");
    assert_eq!(plugin("_hparams_/experiment"), "hparams");
    let text = String::from_utf8(all["config"][0].1.get_tensor().get_string_val()[0].clone()).unwrap();
    assert!(plugin("config") == "text" && text.contains("transformer_dim: 32"), "{text}");
    let start = tensorboard_proto::plugin_hparams::HParamsPluginData::parse_from_bytes(
        all["_hparams_/session_start_info"][0].1.get_metadata().get_plugin_data().get_content(),
    )
    .unwrap();
    assert_eq!(start.get_session_start_info().get_hparams()["model.transformer_dim"].get_number_value(), 32.0);

    // A second run finds every stage done and skips it.
    let again = run("pipeline", &a);
    assert!(
        again.contains("eve: finished earlier") && again.contains("compensate:") && again.contains("skipping"),
        "{again}"
    );
    // A changed config on the same run folder is refused rather than mixed in.
    let mut changed = a.clone();
    changed.push("learning_rate=0.01".into());
    let out = Command::new(common::bin()).arg("train-eve").args(&changed).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("different config"), "{err}");
    let tiny = radarmoseve::config::Config::load(Some(Path::new(&a[1])), &[]).unwrap().learning_rate;
    assert!(err.contains(&format!("(learning_rate: {tiny} → 0.01)")), "the one differing key is named: {err}");

    let render = ["--run".into(), run_dir.display().to_string(), format!("data_path={}", data.display())];
    run("render", &render);
    // The sequence video of three test frames: a looping GIF of three BEV pictures.
    let frames: Vec<u32> =
        radarmoseve::data::moseve::read(&data).unwrap().split(radarmoseve::data::Split::Test).to_vec();
    let pick: Vec<String> = frames[frames.len() - 3..].iter().map(|n| n.to_string()).collect();
    let said = run(
        "render",
        &[&render[..], &["--video".into(), "--force".into(), "--frames".into(), pick.join(",")]].concat(),
    );
    assert!(said.contains("sequence.gif (3 frames)"), "{said}");
    let mut gif = gif::DecodeOptions::new()
        .read_info(std::fs::File::open(run_dir.join("pictures/sequence.gif")).unwrap())
        .unwrap();
    let mut count = 0;
    while gif.read_next_frame().unwrap().is_some() {
        count += 1;
    }
    assert_eq!((count, gif.width(), gif.height()), (3, 1050, 800));
    let images = tensorboard_values(&run_dir.join("tb"));
    let curves = images["pictures/curves"][0].1.get_image();
    assert!(
        curves.get_encoded_image_string().starts_with(b"\x89PNG") && curves.get_width() == 1200,
        "the curves in TensorBoard"
    );
    check_report(&run_dir, &results);

    // Other data under the run: the run's velocity predictions name other frames by the
    // same numbers, so evaluate gives no MOS rows and says how to get them, rather than
    // mix them up.
    let other = common::synth(&dir.join("other"), 400, 77);
    let own = std::fs::read_to_string(run_dir.join("results.json")).unwrap();
    let on_other = ["--run".into(), run_dir.display().to_string(), format!("data_path={}", other.display())];
    let out = run("evaluate", &on_other);
    assert!(out.contains("no MOS rows: no velocity predictions of data; run `radarmoseve compensate --run"), "{out}");
    assert!(out.contains("results-data.json"), "other data's tables go beside the run's own: {out}");
    assert_eq!(std::fs::read_to_string(run_dir.join("results.json")).unwrap(), own);
    // The cross-sequence case: the run's models compensate the other data into its own
    // folder, beside the run's predictions and MOS model, which stay; then its MOS rows.
    let own_velocities = std::fs::read(run_dir.join("velocity_pred/predictions.csv")).unwrap();
    let said = run("compensate", &on_other);
    assert!(said.contains("velocity_pred-data"), "{said}");
    assert_eq!(std::fs::read(run_dir.join("velocity_pred/predictions.csv")).unwrap(), own_velocities);
    assert!(run_dir.join("mos/best.safetensors").exists(), "the run's MOS model stays");
    let source = std::fs::read_to_string(run_dir.join("velocity_pred-data/SOURCE")).unwrap();
    assert!(source.starts_with(&format!("{}\n", other.display())), "{source}");
    let out = run("evaluate", &on_other);
    assert!(!out.contains("no MOS rows"), "{out}");
    let cross = radarmoseve::evaluate::Results::read(&run_dir.join("results-data.json")).unwrap();
    assert!(cross.mos.iter().any(|r| r.id == radarmoseve::evaluate::MethodId::LearnedMos), "{:?}", cross.mos);
    // On other data every parameter chosen on a validation split (the selection, the
    // consensus window, the paper head's σ) is chosen on the run's own: the other data's
    // train and validation labels, here all set to a standstill, change none of its rows.
    let relabelled = dir.join("relabelled");
    assert!(Command::new("cp").arg("-r").arg(&other).arg(&relabelled).status().unwrap().success());
    for split in ["train", "val"] {
        for name in std::fs::read_to_string(relabelled.join(format!("{split}.txt"))).unwrap().split_whitespace() {
            let frame = name.trim_end_matches(".xyz");
            std::fs::write(relabelled.join("speed").join(format!("{frame}.txt")), "0 0 0\n").unwrap();
        }
    }
    let out = run(
        "evaluate",
        &["--run".into(), run_dir.display().to_string(), format!("data_path={}", relabelled.display())],
    );
    assert!(out.contains("not the data evaluated"), "the notes say where the parameters were chosen: {out}");
    let again = radarmoseve::evaluate::Results::read(&run_dir.join("results-relabelled.json")).unwrap();
    let maes = |r: &radarmoseve::evaluate::Results| {
        let rows =
            r.eve.iter().map(|e| (e.method.clone(), e.metrics.mae, e.calibration.as_ref().map(|c| c.within_1_sigma)));
        rows.collect::<Vec<_>>()
    };
    assert_eq!(maes(&again), maes(&cross), "the other data's labels outside its test split play no part");
    // Another dataset in a folder of the same name is not the one those speeds were made
    // on: it gets a folder of its own, keyed by its fingerprint too, and the first stays.
    let third = common::synth(&dir.join("third"), 400, 78);
    let on_third = ["--run".into(), run_dir.display().to_string(), format!("data_path={}", third.display())];
    let out = run("evaluate", &on_third);
    assert!(out.contains("no MOS rows: no velocity predictions of data-"), "{out}");
    let first = std::fs::read(run_dir.join("velocity_pred-data/predictions.csv")).unwrap();
    let said = run("compensate", &on_third);
    let keyed: Vec<String> = std::fs::read_dir(&run_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("velocity_pred-data-"))
        .collect();
    assert_eq!(keyed.len(), 1, "{keyed:?}: {said}");
    let source = std::fs::read_to_string(run_dir.join(&keyed[0]).join("SOURCE")).unwrap();
    assert!(source.starts_with(&format!("{}\n", third.display())), "{source}");
    assert_eq!(std::fs::read(run_dir.join("velocity_pred-data/predictions.csv")).unwrap(), first, "the first stays");
    let out = run("evaluate", &on_third);
    assert!(!out.contains("no MOS rows"), "{out}");
    let tag = keyed[0].trim_start_matches("velocity_pred-");
    assert!(run_dir.join(format!("results-{tag}.json")).exists() && run_dir.join("results-data.json").exists());
    // The same data under another path is the same data.
    let copy = dir.join("data-copy");
    assert!(Command::new("cp").arg("-r").arg(&data).arg(&copy).status().unwrap().success());
    let out =
        run("evaluate", &["--run".into(), run_dir.display().to_string(), format!("data_path={}", copy.display())]);
    assert!(!out.contains("no MOS rows") && out.contains("wrote") && out.contains("results.json"), "{out}");
    let again: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("results.json")).unwrap()).unwrap();
    assert_eq!(again["mos"], results["mos"], "the same data gives the same MOS tables");

    // Every point of the frame, next to the paper's N sampled points: the full-frame row
    // labels each point of a frame once, so its point count is the frames' own whatever N
    // is; on frames of fewer than N points (this data has at most 220; N = 256 below),
    // which the sampled protocol also sees nearly whole, the two rows agree. Not exactly:
    // the sampled points repeat (drawn with replacement) and each chunk's fill differs.
    let row = |r: &serde_json::Value, id: &str| {
        let rows = r["mos"].as_array().unwrap();
        rows.iter().find(|m| m["id"] == id).cloned().unwrap_or_else(|| panic!("no {id} row: {}", r["mos"]))
    };
    let (sampled, full) = (row(&results, "learned-mos"), row(&results, "learned-mos-full-frame"));
    let frames = sampled["frames"].as_u64().unwrap();
    assert_eq!(full["frames"].as_u64(), Some(frames));
    assert_eq!(sampled["points"].as_u64(), Some(frames * 64));
    run("evaluate", &["--run".into(), run_dir.display().to_string(), "num_point=256".into()]);
    let wide: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("results.json")).unwrap()).unwrap();
    let (sampled_n, full_n) = (row(&wide, "learned-mos"), row(&wide, "learned-mos-full-frame"));
    assert_eq!(full_n["points"], full["points"], "each point once, whatever N");
    assert_eq!(sampled_n["points"].as_u64(), Some(frames * 256));
    assert!(full["points"].as_u64().unwrap() < frames * 256, "{full}");
    let miou = |r: &serde_json::Value| r["iou_per_frame"]["mean"].as_f64().unwrap();
    assert!((miou(&full_n) - miou(&sampled_n)).abs() < 0.1, "full frame {full_n}\nsampled {sampled_n}");
}

/// `report` writes one self-contained page of the run, and a real browser (Debian's
/// chromium, headless) renders it: every table and picture is in the page it loaded, the
/// pictures decoded (their colours are on the screenshot), and nothing else was fetched.
fn check_report(run_dir: &Path, results: &serde_json::Value) {
    run("report", &[run_dir.display().to_string()]);
    let page = std::fs::read_to_string(run_dir.join("report.html")).unwrap();
    assert!(!page.contains("src=\"http") && !page.contains("href="), "the page is self-contained");
    let pictures = std::fs::read_dir(run_dir.join("pictures")).unwrap().count();
    assert_eq!(page.matches("<img ").count(), pictures);
    // A table for every set of results with rows: overall, each category, the turning frames
    // (a category may have EVE pairs and no MOS pair in the split).
    let sets: Vec<&serde_json::Value> = std::iter::once(results)
        .chain(results["categories"].as_array().unwrap())
        .chain(results.get("turning"))
        .collect();
    let tables =
        sets.iter().flat_map(|r| ["eve", "mos"].map(|k| !r[k].as_array().unwrap().is_empty())).filter(|t| *t).count();
    assert!(tables >= 6, "overall and per category: {results}");
    assert_eq!(page.matches("<table>").count(), tables);
    assert!(page.contains("<td class=\"paper\">MAE (m/s) 0.182</td>"), "the paper's number beside the learned EVE");
    assert!(page.contains("<td class=\"paper\">mIoU (frame) 0.702</td>"), "and beside the learned MOS");
    assert!(page.contains("<th>within 1σ</th>") && page.contains("<th>acc (all points)</th>"), "the tables' headings");
    assert!(
        !page.contains("<th>precision_0_1</th>") && !page.contains("<th>accuracy.static_</th>"),
        "no JSON key as a heading"
    );
    let Some(chromium) = ["/usr/bin/chromium", "/usr/bin/chromium-browser"].into_iter().find(|p| Path::new(p).exists())
    else {
        common::skip("no chromium (make test installs Debian's chromium where it runs as root)");
        return;
    };
    let profile = run_dir.join("chromium-profile");
    let shot = run_dir.join("report.png");
    let browser = |extra: &[String]| {
        Command::new(chromium)
            .args(["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run"])
            .args(["--disable-background-networking", "--disable-component-update", "--disable-sync"])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg("--window-size=1400,8000")
            .args(extra)
            .arg(format!("file://{}", run_dir.join("report.html").display()))
            .output()
            .unwrap()
    };
    let dom = browser(&["--dump-dom".into()]);
    let dom = String::from_utf8_lossy(&dom.stdout);
    assert_eq!(dom.matches("<table>").count(), tables, "the browser's DOM holds every table");
    assert_eq!(dom.matches("<img ").count(), pictures, "and every picture");
    let out = browser(&[format!("--screenshot={}", shot.display())]);
    assert!(shot.exists(), "no screenshot: {}", String::from_utf8_lossy(&out.stderr));
    let img = image::open(&shot).unwrap().to_rgb8();
    // The curves and bird's-eye views draw in the paper's red and blue: only a decoded
    // picture puts them on the page, whose own text is black on white.
    let red = img.pixels().filter(|p| p.0 == [220, 30, 30]).count();
    let blue = img.pixels().filter(|p| p.0 == [40, 80, 230]).count();
    assert!(red > 50 && blue > 50, "pictures rendered: {red} red and {blue} blue pixels");

    // A finished run without pictures: report draws them (as `render` would) and shows
    // them; it takes the folder as --run too.
    let rendered = run_dir.join("pictures-rendered");
    std::fs::rename(run_dir.join("pictures"), &rendered).unwrap();
    let said = run("report", &["--run".into(), run_dir.display().to_string()]);
    assert!(said.contains("the run had no pictures; drew"), "{said}");
    let drawn: Vec<String> = std::fs::read_dir(run_dir.join("pictures"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    for name in ["curves.png", "speed.png"] {
        assert!(drawn.iter().any(|n| n == name), "{name} drawn: {drawn:?}");
    }
    assert!(drawn.iter().any(|n| n.starts_with("bev_")), "bird's-eye views drawn: {drawn:?}");
    let page = std::fs::read_to_string(run_dir.join("report.html")).unwrap();
    assert_eq!(page.matches("<img ").count(), drawn.len(), "and shown");
    std::fs::remove_dir_all(run_dir.join("pictures")).unwrap();
    std::fs::rename(&rendered, run_dir.join("pictures")).unwrap();
}

#[test]
fn interrupted_and_resumed_training_equals_an_uninterrupted_run() {
    let dir = common::tmpdir("resume");
    let data = dataset(&dir);
    let whole = args(&data, &dir.join("whole"));
    run("train-eve", &whole);

    // Ctrl-C during the second epoch, then --resume.
    let cut = args(&data, &dir.join("cut"));
    let mut child = Command::new(common::bin())
        .arg("train-eve")
        .args(&cut)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = BufReader::new(child.stdout.take().unwrap());
    let mut sent = false;
    // Read to the end: the trainer keeps printing until it stops.
    for line in stdout.lines() {
        let line = line.unwrap();
        // The summary line of the first epoch, not its progress lines.
        if !sent && line.starts_with("eve epoch 1/") && line.contains(": loss") {
            Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
            sent = true;
        }
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the run was not interrupted");
    assert!(stderr.contains("resume with:") && stderr.contains("--resume"), "{stderr}");
    let done = metrics(&dir.join("cut/tiny")).len();
    assert!((1..EVE_EPOCHS).contains(&done), "{done} epochs before the interrupt");

    let mut resume = cut.clone();
    resume.push("--resume".into());
    let log = run("train-eve", &resume);
    assert!(log.contains(&format!("resuming after epoch {done}")), "{log}");

    let load = |p: PathBuf| common::read(&p);
    for file in ["last.safetensors", "best.safetensors", "optimizer.safetensors"] {
        let (a, b) = (load(dir.join("whole/tiny/eve").join(file)), load(dir.join("cut/tiny/eve").join(file)));
        assert_eq!(a.len(), b.len());
        for (k, t) in &a {
            assert!(t.equal(&b[k]), "{file}: {k} differs between the resumed and the uninterrupted run");
        }
    }
    assert_eq!(
        common::metrics_without_timings(&dir.join("whole/tiny")),
        common::metrics_without_timings(&dir.join("cut/tiny"))
    );
}

/// The Doppler-fit head through the EVE stage, the velocity pass, evaluate and infer: its
/// row carries a σ calibration next to the new classical rows, the velocity pass writes
/// σ, and infer writes σ per frame and flags exactly the frames above the bound.
#[test]
fn the_doppler_fit_head_trains_evaluates_and_flags_uncertain_frames() {
    let dir = common::tmpdir("fit-head");
    let data = hard_dataset(&dir);
    let mut a = args(&data, &dir.join("runs"));
    // More neighbours than tiny's coarsest level holds, for the config's note.
    a.extend(["model.eve_head=doppler_fit", "eve.epoch=2", "model.nneighbor=8"].map(String::from));
    let log = run("train-eve", &a);
    assert!(log.contains("eve epoch 2/2"), "{log}");
    assert!(log.contains("note: model.nneighbor = 8"), "the config's note, when the run opens: {log}");
    let run_dir = dir.join("runs/tiny");
    let epochs = metrics(&run_dir);
    assert!(epochs.iter().all(|e| e["train_fit"].is_number() && e["train_nll"].is_number()));
    // σ is calibrated each epoch, and the best epoch's scale is the one its checkpoint
    // carries (a buffer, so that the export carries it too).
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("eve/state.json")).unwrap()).unwrap();
    let best = state["best_epoch"].as_i64().unwrap() + 1; // state.json counts from 0
    let best = epochs.iter().find(|e| e["epoch"].as_i64() == Some(best)).unwrap();
    let scale = best["val_sigma_scale"].as_f64().unwrap();
    let saved = common::read(&run_dir.join("eve/best.safetensors"));
    let (name, buffer) = saved.iter().find(|(k, _)| k.ends_with("sigma_scale")).expect("a σ scale in the checkpoint");
    assert!((buffer.double_value(&[0]) - scale).abs() < 1e-6, "{name} = {buffer} against the best epoch's {scale}");
    let rd = run_dir.display().to_string();
    let log = run("evaluate", &["--run".into(), rd.clone()]);
    assert!(!log.contains("note: model.nneighbor"), "said once, not by every command on the run: {log}");
    for row in [
        "| RadarMOSEVE, Doppler-fit head (learned) |",
        "| RANSAC, full frame |",
        "| learned-prior consensus (k = ",
        "| learned selection among consistent sets |",
    ] {
        assert!(log.contains(row), "{row} missing:\n{log}");
    }
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("results.json")).unwrap()).unwrap();
    let c = &results["eve"][0]["calibration"];
    let (one, two) = (c["within_1_sigma"].as_f64().unwrap(), c["within_2_sigma"].as_f64().unwrap());
    let row = |name: &str| {
        results["eve"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["method"] == name)
            .unwrap_or_else(|| panic!("no {name} row"))
    };
    assert!(row("ICP (point-to-point)")["calibration"].is_null(), "ICP gives no σ");
    assert!(row("learned selection among consistent sets")["calibration"].is_object(), "the selection's σ");
    // The generator records the true motion: the planar fits have a lateral error, ICP none.
    for (name, lateral) in [
        ("RadarMOSEVE, Doppler-fit head (learned)", true),
        ("RANSAC, full frame", true),
        ("learned selection among consistent sets", true),
        ("ICP (point-to-point)", false),
    ] {
        assert_eq!(row(name)["lateral_mae"].is_number(), lateral, "{}", row(name));
    }

    run("compensate", &a);
    let csv = std::fs::read_to_string(run_dir.join("velocity_pred/predictions.csv")).unwrap();
    assert!(csv.starts_with("frame,split,previous,predicted_speed,true_speed,sigma,predicted_lateral\n"));
    let column = |l: &str, i: usize| l.split(',').nth(i).unwrap().parse::<f64>().unwrap();
    // The calibration in the table is the share of the test frames whose error is within
    // 1σ and 2σ, as the velocity pass's own predictions of them say (to a frame: the
    // file rounds to 4 decimals).
    let test: Vec<&str> = csv.lines().skip(1).filter(|l| l.split(',').nth(1) == Some("test")).collect();
    let within = |k: f64| {
        test.iter().filter(|l| (column(l, 3) - column(l, 4)).abs() < k * column(l, 5)).count() as f64
            / test.len() as f64
    };
    let frame = 1.0 / test.len() as f64 + 1e-9;
    assert!(
        (within(1.0) - one).abs() <= frame && (within(2.0) - two).abs() <= frame,
        "{c} against {}, {}",
        within(1.0),
        within(2.0)
    );

    // Infer needs a MOS model too.
    run("train-mos", &a);
    let infer = |data: &Path, name: &str, max_sigma: &str, max_step: &str| {
        let out = dir.join(name);
        let log = run(
            "infer",
            &[
                "--run".into(),
                rd.clone(),
                "--data".into(),
                data.display().to_string(),
                "--out".into(),
                out.display().to_string(),
                "--max-sigma".into(),
                max_sigma.into(),
                "--max-speed-step".into(),
                max_step.into(),
            ],
        );
        let summary = std::fs::read_to_string(out.join("summary.csv")).unwrap();
        assert!(summary.starts_with(
            "frame,points,status,predicted_speed,sigma,flagged,flag,moving_points,ransac_speed,true_speed,predicted_lateral,lateral_sigma\n"
        ));
        let ok: Vec<Vec<String>> = summary
            .lines()
            .filter(|l| l.contains(",ok,"))
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect();
        assert!(!ok.is_empty(), "{log}");
        assert!(ok.iter().all(|r| r[10].parse::<f32>().is_ok_and(f32::is_finite)), "the head's lateral speed");
        ok
    };
    let share = |rows: &[Vec<String>], flag: &str| {
        rows.iter().filter(|r| r[5] == (!flag.is_empty() as u8).to_string() && r[6] == flag).count() as f64
            / rows.len() as f64
    };
    let loose = infer(&data, "loose", "1000000", "1000000");
    assert_eq!(share(&loose, ""), 1.0, "nothing is flagged");
    // A bound between two of the frames' σs flags exactly the frames above it.
    let sigma = |r: &Vec<String>| r[4].parse::<f64>().unwrap();
    let mut sigmas: Vec<f64> = loose.iter().map(sigma).collect();
    sigmas.sort_by(f64::total_cmp);
    sigmas.dedup();
    let bound = (sigmas[sigmas.len() / 2 - 1] + sigmas[sigmas.len() / 2]) / 2.0;
    let tight = infer(&data, "tight", &bound.to_string(), "1000000");
    assert_eq!(tight.len(), loose.len());
    for (t, l) in tight.iter().zip(&loose) {
        let flagged = t[5] == "1" && t[6] == "sigma";
        assert_eq!(flagged, sigma(l) > bound, "frame {}: σ {} against the bound {bound}", l[0], l[4]);
    }

    // The paper's ill-posed case: in frames 250–254 every point moves with the sensor, so
    // its Doppler is zero, as if the sensor stood still, and the fit says so. With infer's
    // default bounds such a frame is flagged whatever its σ: above 1 m/s by σ, below by the
    // jump of over 2 + 1 m/s per frame from the last trusted speed (the true speed is about
    // 7 m/s here). Frames 180–259, so that the stream has its history.
    let ill = dir.join("ill-posed");
    std::fs::create_dir_all(ill.join("points")).unwrap();
    std::fs::create_dir_all(ill.join("speed")).unwrap();
    let mut list = String::new();
    for n in 180u32..260 {
        let name = format!("{n:06}");
        let text = std::fs::read_to_string(data.join(format!("points/{name}.xyz"))).unwrap();
        let text: String = if !(250..255).contains(&n) {
            text
        } else {
            text.lines()
                .map(|l| {
                    let c: Vec<&str> = l.split_whitespace().collect();
                    format!("{} {} {} 0 252\n", c[0], c[1], c[2])
                })
                .collect()
        };
        std::fs::write(ill.join(format!("points/{name}.xyz")), text).unwrap();
        std::fs::copy(data.join(format!("speed/{name}.txt")), ill.join(format!("speed/{name}.txt"))).unwrap();
        list.push_str(&format!("{name}.xyz\n"));
    }
    std::fs::write(ill.join("test.txt"), list).unwrap();
    std::fs::write(ill.join("train.txt"), "").unwrap();
    std::fs::write(ill.join("val.txt"), "").unwrap();
    let rows = infer(&ill, "ill-posed-out", "1", "1");
    let frame = |r: &Vec<String>| r[0].parse::<u32>().unwrap();
    let ill_rows: Vec<&Vec<String>> = rows.iter().filter(|r| (250..255).contains(&frame(r))).collect();
    assert_eq!(ill_rows.len(), 5);
    for r in &ill_rows {
        let (speed, truth): (f32, f32) = (r[3].parse().unwrap(), r[9].parse().unwrap());
        assert!(speed.abs() < 0.5 && truth > 5.0, "the fit sees a standing sensor: {r:?}");
        // Flagged by σ where it is above the bound, and by the jump where it is not.
        let sigma: f32 = r[4].parse().unwrap();
        let why = if sigma > 1.0 { "sigma" } else { "jump" };
        assert_eq!((r[5].as_str(), r[6].as_str()), ("1", why), "{r:?}\n{rows:?}");
    }
}

/// Planar ego-motion (`model.ego_motion=planar`, the Doppler-fit head's forward and lateral
/// speed compensating MOS's input), the learned selection in place of the head's
/// estimate (`model.eve_estimate=selection`, fitted by the velocity pass) and MOS on the
/// ego-motion's evidence (`model.mos_evidence`, scaled by the selection's σs) and the
/// Doppler-fit head's static weights (`model.mos_static_weight`) and the points' support
/// (`model.mos_support`), with the residual MOS head (`model.mos_head=residual`, the
/// supported threshold at step 0, validated as epoch 0 and kept unless an epoch beats it)
/// through every command of a run: the pipeline, evaluate, export and infer in both modes.
#[test]
fn planar_ego_motion_and_the_selection_run_through_the_pipeline_export_and_infer() {
    let dir = common::tmpdir("planar");
    let data = hard_dataset(&dir);
    let mut a = args(&data, &dir.join("runs"));
    a.extend(
        [
            "model.eve_head=doppler_fit",
            "model.ego_motion=planar",
            "model.eve_estimate=selection",
            "model.mos_evidence=true",
            "model.mos_static_weight=true",
            "model.mos_head=residual",
            "model.mos_support=true",
            "eve.epoch=1",
            "mos.epoch=1",
        ]
        .map(String::from),
    );
    let said = run("pipeline", &a);
    let run_dir = dir.join("runs/tiny");
    // Epoch 0, the threshold, was validated and is the bar the kept epoch clears.
    let line = said.lines().find(|l| l.starts_with("mos epoch 0 (the threshold")).expect("an epoch-0 line");
    let untrained: f64 = line.split("val mIoU ").nth(1).unwrap()[..5].parse().unwrap();
    let st = radarmoseve::run::RunDir { root: run_dir.clone() }.state(radarmoseve::task::Task::Mos).unwrap().unwrap();
    let (best, kept) = (st.best_value.unwrap(), st.best_epoch.unwrap());
    assert!(best >= untrained - 1e-3 && (kept == -1 || kept == 0), "{line}; kept epoch {kept} with {best}");
    assert_eq!(st.history.len(), 1, "epoch 0 is not a trained epoch");
    // The velocity pass fitted the selection, which evaluate, export and infer then use.
    let selector = radarmoseve::run::RunDir { root: run_dir.clone() }.selector().unwrap().expect("selector.json");
    assert!(selector.scorer.weights.iter().any(|w| w.abs() > 1e-3), "a fitted scorer: {selector:?}");
    // The points the head weighed in every predicted frame, num_point of them (64 here).
    let velocities = run_dir.join("velocity_pred");
    let names: Vec<String> =
        std::fs::read_dir(&velocities).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    let speeds = names.iter().filter(|n| n.ends_with(".txt")).count();
    let weights: Vec<&String> = names.iter().filter(|n| n.ends_with(".weights")).collect();
    assert_eq!(weights.len(), speeds, "a weights file beside every speed: {names:?}");
    let lines = std::fs::read_to_string(velocities.join(weights[0])).unwrap();
    let w: Vec<f32> = lines.lines().map(|l| l.split(' ').nth(3).unwrap().parse().unwrap()).collect();
    assert_eq!(w.len(), 64);
    // The head's softmax weights average 1 over the frame.
    assert!((w.iter().sum::<f32>() / 64.0 - 1.0).abs() < 1e-3, "{w:?}");
    let csv = std::fs::read_to_string(run_dir.join("velocity_pred/predictions.csv")).unwrap();
    let lateral: Vec<f64> = csv.lines().skip(1).map(|l| l.split(',').nth(6).unwrap().parse().unwrap()).collect();
    assert!(
        lateral.iter().any(|l| l.abs() > 1e-4),
        "the velocity pass wrote the lateral speeds MOS is compensated with"
    );
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("results.json")).unwrap()).unwrap();
    let mos = results["mos"].as_array().unwrap();
    assert!(mos.iter().any(|r| r["method"] == "RadarMOSEVE (learned)"), "{results}");
    assert!(mos.iter().any(|r| r["id"] == "threshold-pass-supported"), "the supported threshold's row: {results}");
    let eve = results["eve"].as_array().unwrap();
    let mae =
        |prefix: &str| eve.iter().find(|r| r["method"].as_str().unwrap().starts_with(prefix)).unwrap()["mae"].as_f64();
    let (head, chosen) = (mae("RadarMOSEVE, Doppler-fit head").unwrap(), mae("learned selection").unwrap());
    assert!(chosen < head, "after one epoch, the selection ({chosen}) beats the head it chooses against ({head})");
    let notes = results["notes"].as_array().unwrap();
    assert!(notes.iter().any(|n| n.as_str().unwrap().contains("the run's own")), "{results}");
    let rd = run_dir.display().to_string();
    run("export", &["--run".into(), rd.clone(), "--out".into(), dir.join("export").display().to_string()]);
    assert!(dir.join("export/stream.pt").exists());
    for (name, extra) in [("stream", vec![]), ("frames", vec!["--frames".to_string()])] {
        let out = dir.join(format!("infer-{name}"));
        let mut args = vec!["--run".into(), rd.clone(), "--data".into(), data.display().to_string()];
        args.extend(["--out".into(), out.display().to_string()]);
        args.extend(extra);
        let said = run("infer", &args);
        assert!(said.contains("predicted"), "{said}");
        let summary = std::fs::read_to_string(out.join("summary.csv")).unwrap();
        let ok: Vec<&str> = summary.lines().filter(|l| l.contains(",ok,")).collect();
        assert!(!ok.is_empty(), "{name}: {said}");
        assert!(ok.iter().all(|l| l.split(',').nth(10).unwrap().parse::<f32>().is_ok()), "{name}: lateral speeds");
    }
}
