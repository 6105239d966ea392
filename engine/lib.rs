//! roadctx: a rule and context knowledge engine with an embedded store, for
//! autonomous-vehicle perception and traffic-monitoring roadside units (RSUs).
//!
//! The engine library owns the context record model ([`record`]), the embedded store
//! ([`store`], the only module that talks to sled) and the ingest path ([`ingest`]).
//! The rule language lives in `roadctx-grammar`, sensors and fusion in `roadctx-fusion`.

#[cfg(feature = "parquet")]
pub mod export;
pub mod flow;
pub mod history;
pub mod ingest;
pub mod lsp;
pub mod pipeline;
pub mod record;
pub mod runtime;
#[cfg(feature = "serve")]
pub mod serve;
pub mod store;
pub mod sumo;
pub mod writer;
