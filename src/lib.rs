//! radarmoseve: RadarMOSEVE (AAAI 2024) on libtorch. Ego-velocity estimation and moving
//! object segmentation from a single 4D mmWave radar.

pub mod adapt;
pub mod baselines;
pub mod cli;
pub mod commands;
pub mod config;
pub mod data;
pub mod device;
pub mod distributed;
pub mod egomotion;
pub mod evaluate;
pub mod ffi;
pub mod fsutil;
pub mod live;
pub mod loss;
pub mod metrics;
pub mod model;
pub mod neighbours;
pub mod ops;
pub mod points;
pub mod predict;
pub mod progress;
pub mod python;
pub mod rng;
pub mod run;
pub mod task;
pub mod train;
pub mod weights;
