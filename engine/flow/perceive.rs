//! One scene frame through perception into records: the fusion pipeline (readers, context γ,
//! gate ρ, the selected branches, box fusion, tracker, decision fusion) and the one mapping
//! from its fused context to context records ([`crate::pipeline::context_records`]).
//! `roadctx run` and the daemon's live sensors (`[sensors]`) both go through [`Perceiver`],
//! so a frame a unit perceives live gives the records a recorded run of it gives. The
//! tracker assigns the lanes of the site file the rules are given (its lane centre lines put
//! into the sensor frame from the scene's site); without a site, records carry no `lane` and
//! the rules fall back to their own site or learned lanes.

use std::path::{Path, PathBuf};

use roadctx_fusion::pipeline::{FrameResult, Pipeline, PipelineConfig, Scene};
use roadctx_fusion::scene::Lanes;

use crate::runtime::site::{Site, SiteError};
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
    /// The site file is missing or malformed.
    #[error(transparent)]
    Site(#[from] SiteError),
}

impl From<roadctx_fusion::scene::SceneError> for PerceiveError {
    fn from(e: roadctx_fusion::scene::SceneError) -> Self {
        PerceiveError::Pipeline(e.into())
    }
}

/// The lanes of a site file in the sensor frame of a sensor at `sensor` (lat, lon, heading).
pub fn site_lanes(site: &Path, sensor: [f64; 3]) -> Result<Lanes, SiteError> {
    let s = Site::load(site)?;
    Ok(Lanes::from_wgs84(
        sensor,
        s.lanes.iter().map(|l| {
            let pts = l
                .line
                .iter()
                .map(|&(x, y)| {
                    let (lat, lon) = s.unproject(x, y);
                    [lat, lon]
                })
                .collect();
            (l.id.clone(), l.width_m, pts)
        }),
    ))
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
    /// Opens a scene folder (`docs/scene-layout.md`) whose road has the lanes of `site`
    /// (a site file; `None`: no lanes).
    pub fn open(
        dir: &Path,
        config: PipelineConfig,
        unit: Option<&str>,
        site: Option<&Path>,
    ) -> Result<Perceiver, PerceiveError> {
        let mut scene = Scene::open(dir)?;
        if let Some(site) = site {
            scene.lanes = site_lanes(site, scene.manifest.site)?;
        }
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
