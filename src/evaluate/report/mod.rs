//! The tables of `Results` as the run keeps them: `results.md` (Markdown), TensorBoard
//! scalars and the per-frame rows (`frames`), with the columns the HTML report shares.

mod board;
pub mod frames;
mod markdown;

pub use board::board_tables;
pub use markdown::markdown;

/// A column of the EVE or MOS tables: its key in `results.json` (dotted into nested
/// objects), its heading and its decimals. One list for the Markdown tables and the report.
pub struct Column {
    pub key: &'static str,
    pub head: &'static str,
    pub decimals: usize,
}

const fn column(key: &'static str, head: &'static str, decimals: usize) -> Column {
    Column { key, head, decimals }
}

/// The EVE table's columns, the lateral MAE's only where some row has one.
pub fn eve_columns(lateral: bool) -> &'static [Column] {
    &EVE_COLUMNS[..EVE_COLUMNS.len() - !lateral as usize]
}

/// Every column of the EVE table, the lateral MAE last.
const EVE_COLUMNS: [Column; 9] = [
    column("mae", "MAE (m/s)", 3),
    column("mse", "MSE", 3),
    column("precision_0_1", "prec@0.1", 3),
    column("precision_0_3", "prec@0.3", 3),
    column("precision_0_5", "prec@0.5", 3),
    column("calibration.within_1_sigma", "within 1σ", 2),
    column("calibration.within_2_sigma", "within 2σ", 2),
    column("calibration.confidently_wrong", "confidently wrong", 3),
    column("lateral_mae", "lateral MAE", 3),
];

pub const MOS_COLUMNS: [Column; 9] = [
    column("iou_per_frame.static_", "IoU static", 3),
    column("iou_per_frame.moving", "IoU moving", 3),
    column("iou_per_frame.mean", "mIoU (frame)", 3),
    column("iou_confusion.mean", "mIoU (confusion)", 3),
    column("f1.static_", "F1 static", 3),
    column("f1.moving", "F1 moving", 3),
    column("accuracy.static_", "acc static", 3),
    column("accuracy.moving", "acc moving", 3),
    column("overall_accuracy", "acc (all points)", 3),
];
