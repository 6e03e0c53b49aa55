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
    for v in variants {
        let miou = v["mos"].as_array().unwrap().iter().find(|e| e[0] == "iou_per_frame.mean").unwrap();
        assert_eq!(miou[1]["n"], 2);
        assert!(miou[1]["std"].as_f64().is_some_and(|s| s.is_finite() && s >= 0.0), "{v}");
    }
    let md = std::fs::read_to_string(root.join("results.md")).unwrap();
    assert!(md.contains("over 2 seeds (1, 2)") && md.contains(" ± ") && md.contains("no-cross-attention"), "{md}");
    assert!(root.join("results.png").exists());
    let again = study();
    let text = String::from_utf8_lossy(&again.stdout);
    assert!(again.status.success());
    assert_eq!(text.matches("has its results; skipping").count(), 4, "{text}");
}
