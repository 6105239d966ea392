//! One scene frame through perception into records: the fusion pipeline (readers, context γ,
//! gate ρ, the selected branches, box fusion, tracker, decision fusion) and the one mapping
//! from its fused context to context records ([`crate::pipeline::context_records`]).
//! `roadctx run` and the daemon's live sensors (`[sensors]`) both go through [`Perceiver`],
//! so a frame a unit perceives live gives the records a recorded run of it gives.

use std::path::{Path, PathBuf};

use roadctx_fusion::pipeline::{FrameResult, Pipeline, PipelineConfig, Scene};

use crate::store::NewRecord;

/// Why a frame could not be perceived.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PerceiveError {
    /// The pipeline failed on the frame (a sensor file missing or malformed, the detector).
    #[error(transparent)]
    Pipeline(#[from] roadctx_fusion::pipeline::PipelineError),
    /// The fused frame did not make valid records.
    #[error(transparent)]
    Records(#[from] crate::pipeline::PipelineError),
}

/// A perceived frame: what the pipeline found and the records it makes.
pub struct Perceived {
    /// The pipeline's result (context, gate choice, detections, fused context, times).
    pub result: FrameResult,
    /// The frame's context records, validated, as the store takes them.
    pub records: Vec<NewRecord>,
}

/// The pipeline over one scene folder, keeping its tracks between frames, and the unit id
/// its records carry as `source`.
pub struct Perceiver {
    /// The pipeline (its scene, settings and state).
    pub pipeline: Pipeline,
    unit: Option<String>,
}

impl Perceiver {
    /// Opens a scene folder (`docs/scene-layout.md`).
    pub fn open(
        dir: &Path,
        config: PipelineConfig,
        unit: Option<&str>,
    ) -> Result<Perceiver, PerceiveError> {
        let scene = Scene::open(dir)?;
        Ok(Perceiver {
            pipeline: Pipeline::new(scene, config),
            unit: unit.map(str::to_string),
        })
    }

    /// The scene folder.
    pub fn dir(&self) -> &PathBuf {
        &self.pipeline.scene.dir
    }

    /// Runs frame `i` and makes its records.
    pub fn frame(&mut self, i: usize) -> Result<Perceived, PerceiveError> {
        let result = self.pipeline.frame(i)?;
        let records = crate::pipeline::context_records(&result.fused, self.unit.as_deref())?;
        Ok(Perceived { result, records })
    }
}
