//! The frame path every verb shares: a checked rule set, built into an [`rules::Evaluator`]
//! that groups records into frames per source and runs one rule engine per source, turning
//! what the rules report into [`rules::Event`] messages (start / update / end) for the sinks
//! (store, stdout, JSONL, MQTT).
//!
//! `roadctx run`, `roadctx demo`, `roadctx serve` (its worker and its restart replay) and the
//! embedding example use it; none of it needs the `serve` feature, so a program that embeds
//! roadctx's rules in its own loop links no MQTT. Perception feeds it through
//! [`perceive`]: a scene frame through the fusion pipeline into the records the rules see.
//!
//! Event time is data time: a frame is evaluated when the next frame of its source arrives
//! or at [`rules::Evaluator::finish`]. Only a live daemon ages out a source that went silent
//! on its own clock, and only because it asks to ([`runtime::RuntimeFactory::silent_after`]).

pub mod backtest;
pub mod check;
pub mod perceive;
pub mod rules;
pub mod runtime;
