//! `results.md`: every table of `Results`, then its notes.

use super::{eve_columns, Column, MOS_COLUMNS};
use crate::evaluate::origins::{Count, OriginErrors, STATIC};
use crate::evaluate::results::{EveRow, MosRow, Results};
use std::fmt::Write as _;

pub fn markdown(r: &Results) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "## Ego-velocity estimation ({} split, {} frame pairs)\n", r.split, r.eve_pairs);
    eve_table(&mut out, &r.eve);
    if !r.mos.is_empty() {
        let _ = writeln!(out, "\n## Moving object segmentation ({} split, {} frame pairs)\n", r.split, r.mos_pairs);
        mos_table(&mut out, &r.mos);
    }
    if let Some(errors) = &r.origins {
        let _ = writeln!(out, "\n## MOS errors by origin ({} split)\n", r.split);
        origin_table(&mut out, errors);
    }
    let subsets = r.categories.iter().map(|c| (format!("{} frames", c.category), &c.tables));
    let turning =
        r.turning.iter().map(|t| (format!("Turning frames (|yaw rate| > {} rad/s)", t.yaw_rate_above), &t.tables));
    for (heading, t) in subsets.chain(turning) {
        let _ = writeln!(out, "\n## {heading}\n");
        let _ = writeln!(out, "Ego-velocity estimation, {} frame pairs:\n", t.eve_pairs);
        eve_table(&mut out, &t.eve);
        if !t.mos.is_empty() {
            let _ = writeln!(out, "\nMoving object segmentation, {} frame pairs:\n", t.mos_pairs);
            mos_table(&mut out, &t.mos);
        }
    }
    let _ = writeln!(out);
    for n in &r.notes {
        let _ = writeln!(out, "- {n}");
    }
    out
}

/// A Markdown table's heading and rule lines over `columns`.
fn heading(out: &mut String, columns: &[Column]) {
    let heads: Vec<&str> = columns.iter().map(|c| c.head).collect();
    let _ = writeln!(out, "| method | {} |", heads.join(" | "));
    let _ = writeln!(out, "|---|{}", "---|".repeat(columns.len()));
}

/// The EVE table; the lateral MAE's column only where some row has one.
fn eve_table(out: &mut String, rows: &[EveRow]) {
    let lateral = rows.iter().any(|r| r.lateral_mae.is_some());
    heading(out, eve_columns(lateral));
    for row in rows {
        let m = &row.metrics;
        let (c1, c2, c3) = row.calibration.map_or(("-".into(), "-".into(), "-".into()), |c| {
            (
                format!("{:.2}", c.within_1_sigma),
                format!("{:.2}", c.within_2_sigma),
                format!("{:.3}", c.confidently_wrong),
            )
        });
        let l = match (lateral, row.lateral_mae) {
            (false, _) => String::new(),
            (true, Some(x)) => format!(" {x:.3} |"),
            (true, None) => " - |".into(),
        };
        let _ = writeln!(
            out,
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {c1} | {c2} | {c3} |{l}",
            row.method, m.mae, m.mse, m.precision_0_1, m.precision_0_3, m.precision_0_5
        );
    }
}

fn mos_table(out: &mut String, rows: &[MosRow]) {
    heading(out, &MOS_COLUMNS);
    for row in rows {
        let m = &row.metrics;
        let _ = writeln!(
            out,
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            row.method,
            m.iou_per_frame.static_,
            m.iou_per_frame.moving,
            m.iou_per_frame.mean,
            m.iou_confusion.mean,
            m.f1.static_,
            m.f1.moving,
            m.accuracy.static_,
            m.accuracy.moving,
            m.overall_accuracy
        );
    }
}

/// Each row's share of wrong calls by origin, with the points counted under each share.
fn origin_table(out: &mut String, rows: &[OriginErrors]) {
    let statics: Vec<String> = STATIC.iter().map(|o| format!("{} called moving", o.name())).collect();
    let _ = writeln!(out, "| method | {} | movers missed, |v'| ≤ τ | movers missed, |v'| > τ |", statics.join(" | "));
    let _ = writeln!(out, "|---|{}", "---|".repeat(STATIC.len() + 2));
    let cell = |c: Count| if c.points == 0 { "-".to_string() } else { format!("{:.3} of {}", c.share(), c.points) };
    for r in rows {
        let cells: Vec<String> =
            STATIC.iter().map(|o| cell(r.false_moving.get(o).copied().unwrap_or_default())).collect();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} |",
            r.method,
            cells.join(" | "),
            cell(r.movers_below),
            cell(r.movers_above)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::categories::Category;
    use crate::data::Split;
    use crate::evaluate::results::{CategoryResults, EveRow, MosRow, Subset};
    use crate::evaluate::MethodId;
    use crate::metrics::{Calibration, EveMetrics, MosMetrics};

    fn results() -> Results {
        let eve = |id, method: &str, pred: &[f32]| EveRow {
            id,
            method: method.into(),
            metrics: EveMetrics::compute(pred, &[1.0, 2.0]),
            calibration: Calibration::compute(pred, &[1.0, 2.0], &[0.5, 0.5]),
            lateral_mae: None,
        };
        let mos = MosRow {
            id: MethodId::LearnedMos,
            method: "learned".into(),
            metrics: MosMetrics::of_frames([(&[0, 1, 1][..], &[0, 1, 0][..])]),
        };
        // A subset without frames: every metric NaN, which JSON writes as null.
        let empty = EveRow {
            id: MethodId::RansacFull,
            method: "RANSAC".into(),
            metrics: EveMetrics::compute(&[], &[]),
            calibration: None,
            lateral_mae: Some(0.25),
        };
        Results {
            split: Split::Test,
            eve_pairs: 2,
            mos_pairs: 1,
            eve: vec![eve(MethodId::Learned, "learned", &[1.5, 2.0])],
            mos: vec![mos],
            categories: vec![CategoryResults {
                category: Category::Sparse,
                tables: Subset { eve_pairs: 0, mos_pairs: 0, eve: vec![empty], mos: Vec::new() },
            }],
            turning: None,
            origins: None,
            notes: vec!["a note".into()],
        }
    }

    #[test]
    fn results_read_back_typed_with_nan_where_json_has_null() {
        let r = results();
        let text = serde_json::to_string_pretty(&r).unwrap();
        assert!(text.contains("\"mae\": null") && text.contains("\"id\": \"learned-mos\""), "{text}");
        let dir = std::env::temp_dir().join(format!("radarmoseve-results-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("results.json");
        std::fs::write(&path, &text).unwrap();
        let back = Results::read(&path).unwrap();
        assert!(back.categories[0].tables.eve[0].metrics.mae.is_nan());
        assert_eq!(back.categories[0].tables.eve[0].lateral_mae, Some(0.25));
        assert_eq!(markdown(&back), markdown(&r));
        let (eve, mos) = back.learned();
        assert_eq!((eve.unwrap().id, mos.unwrap().id), (MethodId::Learned, MethodId::LearnedMos));
        // A row without an id (an older version's results) is refused, naming the file.
        std::fs::write(&path, text.replace("\"id\": \"learned\",", "")).unwrap();
        let e = format!("{:#}", Results::read(&path).unwrap_err());
        assert!(e.contains(&path.display().to_string()) && e.contains("evaluate again"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
