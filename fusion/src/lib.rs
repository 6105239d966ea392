//! roadctx-fusion: everything between a sensor file and a fused context record.
//!
//! Readers for the formats sensors and datasets really produce, data-level fusion
//! (record fusion, estimation, LiDAR–camera geometry, image and audio fusion), detection
//! with box fusion and its evaluation, context identification, gating and decision fusion.
//! Fusion ends here: this crate knows nothing of stores, rules or the command line.

pub mod align;
pub mod audio;
pub mod boxes;
pub mod context;
pub mod decision;
pub mod detect;
pub mod estimate;
pub mod eval;
pub mod gate;
pub mod geometry;
pub mod image_fusion;
pub mod metrics;
pub mod pipeline;
pub mod records;
pub mod scene;
pub mod sensors;
pub mod synth;
pub mod track;
pub mod training;
