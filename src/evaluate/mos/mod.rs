//! The MOS table's methods, one a file.

mod all_static;
mod full_frame;
mod icp_residual;
mod learned;
mod propagated;
mod supported;
mod threshold;

pub use all_static::AllStatic;
pub use full_frame::FullFrame;
pub use icp_residual::IcpResidual;
pub use learned::Network;
pub use propagated::Propagated;
pub use supported::Supported;
pub use threshold::{Source, Threshold};
