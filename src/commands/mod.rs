//! The commands built on the library, one module each: what `cli` dispatches to. Each
//! reads its inputs, runs the library and prints or writes its results; none holds maths
//! of its own that another command needs.

pub mod adapt;
pub mod bench;
pub mod calibrate;
pub mod compare;
pub mod data;
pub mod evaluate;
pub mod export;
pub mod import;
pub mod infer;
pub mod info;
pub mod pipeline;
pub mod render;
pub mod report;
pub mod study;
pub mod view;
