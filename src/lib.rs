//! radarmoseve: RadarMOSEVE (AAAI 2024) on libtorch. Ego-velocity estimation and moving
//! object segmentation from a single 4D mmWave radar.

pub mod cli;
pub mod compensation;
pub mod config;
pub mod data;
pub mod device;
pub mod fsutil;
pub mod loss;
pub mod model;
pub mod neighbours;
pub mod rng;
pub mod weights;
