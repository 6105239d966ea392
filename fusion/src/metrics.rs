//! `metrics`: work in progress (see the module's issue).
