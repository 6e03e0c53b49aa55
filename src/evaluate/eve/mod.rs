//! The EVE table's methods, one a file.

mod consensus;
mod icp;
mod learned;
mod ransac;
mod refit;
mod selection;

pub use consensus::Consensus;
pub use icp::Icp;
pub use learned::Network;
pub use ransac::{FullFrame as RansacFull, Paper as RansacPaper};
pub use refit::Refit;
pub use selection::Selection;
