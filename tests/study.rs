//! A tiny study through the real binary: two variants × two seeds, each an ordinary run,
//! aggregated into mean ± std; a second run of the study skips every finished run.

mod common;

use std::process::Command;

#[test]
fn a_tiny_study_runs_every_variant_and_seed_and_aggregates_them() {
    let dir = common::tmpdir("study");
    let data = common::synth(&dir, 300, 8);
    let study = || {
        Command::new(common::bin())
            .args(["study", concat!(env!("CARGO_MANIFEST_DIR"), "/studies/tiny.yaml")])
            .arg(format!("data_path={}", data.display()))
            .arg(format!("train.out_dir={}", dir.join("runs").display()))
            .output()
            .unwrap()
    };
    let o = study();
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{text}");
    let root = dir.join("runs/tiny-study");
    for variant in ["full", "no-cross-attention"] {
        for seed in [1, 2] {
            let run = root.join(variant).join(format!("seed-{seed}"));
            assert!(
                run.join("results.json").exists() && run.join("eve/best.safetensors").exists(),
                "{}",
                run.display()
            );
            let cfg = std::fs::read_to_string(run.join("config.yaml")).unwrap();
            assert!(cfg.contains(&format!("seed: {seed}")), "each run has its own seed");
        }
    }
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("results.json")).unwrap()).unwrap();
    let variants = results.as_array().unwrap();
    assert_eq!(variants.len(), 2);
    // Each aggregate is the mean and sample standard deviation of the runs' own numbers
    // (the learned model's row, the first of each table).
    for v in variants {
        let name = v["name"].as_str().unwrap();
        for (table, key, pointer) in
            [("mos", "iou_per_frame.mean", "/mos/0/iou_per_frame/mean"), ("eve", "mae", "/eve/0/mae")]
        {
            let per_seed: Vec<f64> = [1, 2]
                .iter()
                .map(|seed| {
                    let p = root.join(name).join(format!("seed-{seed}/results.json"));
                    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
                    r.pointer(pointer).and_then(serde_json::Value::as_f64).unwrap()
                })
                .collect();
            let spread = &v[table].as_array().unwrap().iter().find(|e| e[0] == key).unwrap()[1];
            let mean = (per_seed[0] + per_seed[1]) / 2.0;
            let std = (per_seed[0] - per_seed[1]).abs() / 2f64.sqrt();
            assert_eq!(spread["n"], 2);
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
            assert!(close(spread["mean"].as_f64().unwrap(), mean), "{name} {key}: {spread} from {per_seed:?}");
            assert!(close(spread["std"].as_f64().unwrap(), std), "{name} {key}: {spread} from {per_seed:?}");
        }
    }
    let md = std::fs::read_to_string(root.join("results.md")).unwrap();
    assert!(md.contains("over 2 seeds (1, 2)") && md.contains(" ± ") && md.contains("no-cross-attention"), "{md}");
    assert!(root.join("results.png").exists());
    let again = study();
    let text = String::from_utf8_lossy(&again.stdout);
    assert!(again.status.success());
    assert_eq!(text.matches("has its results; skipping").count(), 4, "{text}");

    // One run evaluated on the train split afterwards: its own tables, the test split's
    // untouched. A results.json of another split (as older versions wrote) makes the study
    // evaluate the test split again rather than average train numbers under "test split".
    let run = root.join("full/seed-1");
    let test_results = std::fs::read_to_string(run.join("results.json")).unwrap();
    let o = Command::new(common::bin())
        .args(["evaluate", "--split", "train", "--run"])
        .arg(&run)
        .arg(format!("data_path={}", data.display()))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read_to_string(run.join("results.json")).unwrap(), test_results);
    let train = std::fs::read_to_string(run.join("results-train.json")).unwrap();
    assert!(train.contains("\"split\": \"train\"") && run.join("results-train.md").exists());
    std::fs::write(run.join("results.json"), &train).unwrap();
    let third = study();
    let text = String::from_utf8_lossy(&third.stdout);
    assert!(third.status.success(), "{text}");
    assert_eq!(text.matches("has its results; skipping").count(), 3, "{text}");
    assert!(text.contains("holds results of the train split"), "{text}");
    let eve_mae = |t: &str| serde_json::from_str::<serde_json::Value>(t).unwrap()["eve"][0]["mae"].as_f64().unwrap();
    assert_eq!(eve_mae(&std::fs::read_to_string(run.join("results.json")).unwrap()), eve_mae(&test_results));
    let again: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("results.json")).unwrap()).unwrap();
    assert_eq!(again, results, "the aggregate is the test split's again");

    // Another data set under the same study: the finished runs were made from the first,
    // so the study refuses, naming the key, rather than aggregate old numbers as new.
    let other = common::synth(&dir.join("other"), 300, 9);
    let o = Command::new(common::bin())
        .args(["study", concat!(env!("CARGO_MANIFEST_DIR"), "/studies/tiny.yaml")])
        .arg(format!("data_path={}", other.display()))
        .arg(format!("train.out_dir={}", dir.join("runs").display()))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("was made with a different config (data_path: "), "{err}");
    assert!(err.contains("pass --force to run it again"), "{err}");
    let unchanged: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("results.json")).unwrap()).unwrap();
    assert_eq!(unchanged, results, "the aggregate is left as it was");
}
