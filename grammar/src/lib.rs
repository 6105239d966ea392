//! roadctx-grammar: the rule language of roadctx.
//!
//! Text goes through `parse` (pest, the only module that imports it) into the typed tree of
//! [`ast`]; `check` resolves names, types, units, parameter ranges and horizons and reports
//! [`diag`]nostics; `fmt` prints a tree back in the one canonical layout. The crate knows
//! nothing of the engine or of fusion.

pub mod ast;
pub mod check;
mod cost;
pub mod diag;
pub mod fmt;
pub mod fsread;
pub mod parse;
pub mod schema;
mod syntax;

pub use check::{check_file, check_str, CheckedFile};
pub use diag::{Code, Diagnostic, Diagnostics, Level};
pub use fmt::{format_file, format_str};
pub use parse::parse_str;
