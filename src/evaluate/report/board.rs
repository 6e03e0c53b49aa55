//! The test tables as TensorBoard scalars.

use crate::evaluate::results::Results;
use crate::run::board::Board;
use crate::run::RunDir;
use anyhow::Result;

/// `test/<table>/<method>/<metric>`, overall and (`test/<category>/…`) per category and
/// for the turning frames.
pub fn board_tables(run: &RunDir, r: &Results) -> Result<()> {
    let mut board = Board::open(run)?;
    let mut put = |prefix: &str, table: &str, rows: serde_json::Value| {
        for row in rows.as_array().into_iter().flatten() {
            let method = row["method"].as_str().unwrap_or("?");
            for (k, v) in row.as_object().into_iter().flatten() {
                if let Some(v) = v.as_f64().filter(|_| k != "frames") {
                    board.scalar(&format!("{prefix}/{table}/{method}/{k}"), v, 0);
                }
            }
        }
    };
    put("test", "eve", serde_json::to_value(&r.eve)?);
    put("test", "mos", serde_json::to_value(&r.mos)?);
    let subsets = r.categories.iter().map(|c| (c.category.name(), &c.tables));
    for (name, t) in subsets.chain(r.turning.iter().map(|t| ("turning", &t.tables))) {
        let prefix = format!("test/{name}");
        put(&prefix, "eve", serde_json::to_value(&t.eve)?);
        put(&prefix, "mos", serde_json::to_value(&t.mos)?);
    }
    board.flush();
    Ok(())
}
