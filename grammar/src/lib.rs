//! roadctx-grammar: the rule language.
