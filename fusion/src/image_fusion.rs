//! `image_fusion`: work in progress (see the module's issue).
