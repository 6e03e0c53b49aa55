//! `radarmoseve evaluate`: the paper's tables for a run, the learned models next to the
//! classical baselines, written to `results.json` and `results.md`.

use crate::baselines::{ransac_ego_velocity, threshold_moving};
use crate::compensation::compensate;
use crate::data::pairs::{eve_pairs, mos_pairs};
use crate::data::sampling::Batch;
use crate::data::Split;
use crate::fsutil::write_atomic;
use crate::metrics::{EveMetrics, MosAccumulator, MosMetrics};
use crate::model::Task;
use crate::train::{evaluate_eve, evaluate_mos, Session};
use crate::weights;
use anyhow::{bail, Result};
use serde::Serialize;
use std::fmt::Write as _;

#[derive(Debug, Serialize)]
pub struct EveRow {
    pub method: String,
    #[serde(flatten)]
    pub metrics: EveMetrics,
}

#[derive(Debug, Serialize)]
pub struct MosRow {
    pub method: String,
    #[serde(flatten)]
    pub metrics: MosMetrics,
}

#[derive(Debug, Serialize)]
pub struct Results {
    pub split: Split,
    pub eve_pairs: usize,
    pub mos_pairs: usize,
    pub eve: Vec<EveRow>,
    pub mos: Vec<MosRow>,
    pub notes: Vec<String>,
}

/// Runs RANSAC on every sample of `pairs`; returns per-sample speeds with the batches.
fn ransac_speeds(s: &Session, pairs: Vec<(u32, u32)>) -> Vec<(Batch, Vec<f32>)> {
    let b = &s.cfg.baselines;
    s.eval_batches(Task::Eve, pairs, None)
        .map(|batch| {
            let speeds = (0..batch.frames.len() as i64)
                .map(|i| {
                    let flat = Vec::<f32>::try_from(batch.x1.get(i).flatten(0, -1)).unwrap();
                    let pts: Vec<[f32; 4]> = flat.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
                    let seed = batch.frames[i as usize].0 as u64 ^ s.cfg.seed as u64;
                    ransac_ego_velocity(&pts, b.ransac_threshold, b.ransac_iterations, seed)
                        .map_or(0.0, |f| f.forward_speed() as f32)
                })
                .collect();
            (batch, speeds)
        })
        .collect()
}

fn threshold_mos(batches: impl Iterator<Item = (Batch, Option<Vec<f32>>)>, threshold: f64) -> MosMetrics {
    let mut acc = MosAccumulator::default();
    for (b, speeds) in batches {
        let x = match speeds {
            Some(sp) => compensate(&b.x1, &crate::train::speeds_tensor(&sp)),
            None => b.x1.shallow_clone(),
        };
        for i in 0..b.frames.len() as i64 {
            let v = Vec::<f32>::try_from(x.get(i).select(-1, 3)).unwrap();
            acc.add_frame(&threshold_moving(&v, threshold), &Vec::<i64>::try_from(b.seg1.get(i)).unwrap());
        }
    }
    acc.finish()
}

pub fn evaluate(s: &Session, split: Split) -> Result<Results> {
    let d = &s.cfg.data;
    let eve_p = eve_pairs(&s.data, split, d.frame_interval, d.min_static_points, true);
    if eve_p.pairs.is_empty() {
        bail!("split {split} has no usable pairs (dropped {})", eve_p.dropped_summary());
    }
    let mut notes = vec![
        format!(
            "{} samples of {} points per frame pair, drawn as in training (seed {})",
            split, s.cfg.num_point, s.cfg.seed
        ),
        "MOS IoU (frame): the reference's per-frame IoU averaged over frames; IoU (confusion): over the whole split"
            .into(),
        "accuracy per class is the class recall over all points, as the reference computes it".into(),
    ];
    let mut eve = Vec::new();
    let eve_model = s.model(Task::Eve);
    weights::load(&eve_model.vs, &s.run.best(Task::Eve))?;
    let (m, _) = evaluate_eve(s, &eve_model, eve_p.pairs.clone());
    eve.push(EveRow { method: "RadarMOSEVE (learned)".into(), metrics: m });
    let ransac = ransac_speeds(s, eve_p.pairs.clone());
    let (p, t): (Vec<f32>, Vec<f32>) = ransac
        .iter()
        .flat_map(|(b, sp)| sp.iter().copied().zip(Vec::<f32>::try_from(b.speed.flatten(0, -1)).unwrap()))
        .unzip();
    eve.push(EveRow { method: "RANSAC (Kellner 2013)".into(), metrics: EveMetrics::compute(&p, &t) });

    let mut mos = Vec::new();
    let speeds = s.predicted_speeds()?;
    let mos_p = mos_pairs(&s.data, split, d.frame_interval, d.min_static_points, &|f| speeds.contains_key(&f));
    if s.run.best(Task::Mos).exists() && !mos_p.pairs.is_empty() {
        let mos_model = s.model(Task::Mos);
        weights::load(&mos_model.vs, &s.run.best(Task::Mos))?;
        mos.push(MosRow {
            method: "RadarMOSEVE (learned)".into(),
            metrics: evaluate_mos(s, &mos_model, mos_p.pairs.clone(), &speeds),
        });
        let th = s.cfg.baselines.mos_threshold;
        let ransac = ransac_speeds(s, mos_p.pairs.clone()).into_iter().map(|(b, sp)| (b, Some(sp)));
        mos.push(MosRow { method: format!("abs(v') > {th} m/s, RANSAC speed"), metrics: threshold_mos(ransac, th) });
        let learned_speed = s.eval_batches(Task::Mos, mos_p.pairs.clone(), Some(&speeds)).map(|b| (b, None));
        mos.push(MosRow {
            method: format!("abs(v') > {th} m/s, EVE speed"),
            metrics: threshold_mos(learned_speed, th),
        });
    } else {
        notes.push("no MOS rows: the run has no MOS model or the split no MOS pairs".into());
    }
    Ok(Results { split, eve_pairs: eve_p.pairs.len(), mos_pairs: mos_p.pairs.len(), eve, mos, notes })
}

pub fn markdown(r: &Results) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "## Ego-velocity estimation ({} split, {} frame pairs)\n", r.split, r.eve_pairs);
    let _ = writeln!(out, "| method | MAE (m/s) | MSE | prec@0.1 | prec@0.3 | prec@0.5 |");
    let _ = writeln!(out, "|---|---|---|---|---|---|");
    for row in &r.eve {
        let m = &row.metrics;
        let _ = writeln!(
            out,
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            row.method, m.mae, m.mse, m.precision_0_1, m.precision_0_3, m.precision_0_5
        );
    }
    if !r.mos.is_empty() {
        let _ = writeln!(out, "\n## Moving object segmentation ({} split, {} frame pairs)\n", r.split, r.mos_pairs);
        let _ = writeln!(out, "| method | IoU static | IoU moving | mIoU (frame) | mIoU (confusion) | F1 static | F1 moving | acc static | acc moving |");
        let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|");
        for row in &r.mos {
            let m = &row.metrics;
            let _ = writeln!(
                out,
                "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
                row.method,
                m.iou_per_frame.static_,
                m.iou_per_frame.moving,
                m.iou_per_frame.mean,
                m.iou_confusion.mean,
                m.f1.static_,
                m.f1.moving,
                m.accuracy.static_,
                m.accuracy.moving
            );
        }
    }
    let _ = writeln!(out);
    for n in &r.notes {
        let _ = writeln!(out, "- {n}");
    }
    out
}

/// Prints the tables and writes `results.json` and `results.md` into the run.
pub fn write(s: &Session, r: &Results) -> Result<()> {
    let md = markdown(r);
    print!("{md}");
    write_atomic(&s.run.root.join("results.json"), serde_json::to_string_pretty(r)?.as_bytes())?;
    write_atomic(&s.run.root.join("results.md"), md.as_bytes())?;
    println!("wrote {} and results.md", s.run.root.join("results.json").display());
    Ok(())
}
