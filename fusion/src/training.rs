//! Training the learned gate on a scene bench (`roadctx bench configs`, `roadctx synth`).
//!
//! Every branch runs on the training frames. The frames are grouped by the context γ gave
//! them (what the gate will see at run time, not the context they were rendered under), and
//! for each context the training measures:
//!
//! * each branch's own mAP: the learned table's weights, which rank the branches for the
//!   top-k gate ([`Gate::Table`]) and weigh them in weighted boxes fusion;
//! * the mAP of the late fusion of every non-empty branch set (63 of them), from the same
//!   branch outputs: the set gate ([`Gate::Set`]) runs, per context, the cheapest set whose
//!   training mAP is within [`SET_TOLERANCE`] of the best set's.
//!
//! A set's cost is the sum of its branches' mean times on the training frames. The camera
//! branches share the background model, which the first of them to run updates; a set with
//! camera + LiDAR but without the camera is charged the camera's time as well, so the
//! estimate errs on the dear side.

use crate::context::Context;
use crate::gate::{Branch, Gate, GateTable};
use crate::pipeline::{late_fuse, mean_ap, Pipeline, PipelineConfig, PipelineError, Scene};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// How far below the best set's training mAP (as a fraction, 0.005 = half a point) a cheaper
/// set may score and still be chosen.
pub const SET_TOLERANCE: f64 = 0.005;

/// One branch set's training numbers for one context.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetScore {
    /// The branches, in [`Branch::ALL`] order.
    pub branches: Vec<Branch>,
    /// mAP of their late fusion on the context's training frames.
    pub map: f64,
    /// Estimated detection time per frame, ms.
    pub cost_ms: f64,
}

/// What the training produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Training {
    /// The learned table: weights per context, with the chosen set per context.
    pub table: GateTable,
    /// Per context, every set's score, best mAP first (ties: cheaper first).
    pub sets: BTreeMap<Context, Vec<SetScore>>,
    /// Each branch's mean time per training frame, ms.
    pub branch_ms: [f64; 6],
}

/// One training frame: its index and each branch's detections.
type FrameOutputs = (usize, Vec<(Branch, Vec<crate::detect::Detection>)>);

/// Trains the learned gate on `frames` of `scene` with `config`'s detectors and late fusion
/// (its gate is replaced by all six branches).
pub fn train_gate(
    scene: &Scene,
    frames: &[usize],
    config: &PipelineConfig,
) -> Result<Training, PipelineError> {
    let cfg = PipelineConfig {
        gate: Gate::Static(Branch::ALL.to_vec()),
        ..config.clone()
    };
    let late = cfg.late;
    let mut p = Pipeline::new(scene.clone(), cfg);
    let mut per: BTreeMap<Context, Vec<FrameOutputs>> = BTreeMap::new();
    let mut spent = [0.0; 6];
    for &i in frames {
        let r = p.frame(i)?;
        for (b, t) in &r.branch_ms {
            spent[b.index()] += t;
        }
        per.entry(r.estimate.label())
            .or_default()
            .push((i, r.branch_outputs));
    }
    let n = frames.len().max(1) as f64;
    let branch_ms = spent.map(|t| t / n);
    let mut scores = BTreeMap::new();
    // each context's labels, read once for its branch scores and its set search
    let mut truth = BTreeMap::new();
    for (ctx, fr) in &per {
        let ids: Vec<usize> = fr.iter().map(|f| f.0).collect();
        let gt = truth.entry(*ctx).or_insert(scene.ground_truth(&ids)?);
        let mut s = [0.0; 6];
        for b in Branch::ALL {
            let d: Vec<_> = fr
                .iter()
                .map(|(i, outs)| (*i, outputs_of(outs, b)))
                .collect();
            s[b.index()] = mean_ap(gt, &d).unwrap_or(0.0);
        }
        scores.insert(*ctx, (s, ids.len()));
    }
    let mut table = GateTable::learned(&scores);
    let mut sets = BTreeMap::new();
    for (ctx, fr) in &per {
        let Some(gt) = truth.get(ctx) else { continue };
        let ranked = table.select(*ctx, 6);
        let mut all = Vec::with_capacity(63);
        for mask in 1u32..64 {
            let branches: Vec<Branch> = Branch::ALL
                .into_iter()
                .filter(|b| mask & (1 << b.index()) != 0)
                .collect();
            // the order and weights the set gate will run them with
            let selected: Vec<(Branch, f64)> = ranked
                .iter()
                .copied()
                .filter(|(b, _)| branches.contains(b))
                .collect();
            let weights: Vec<f64> = selected.iter().map(|s| s.1.max(1e-3)).collect();
            let mut dets = Vec::with_capacity(fr.len());
            for (i, outs) in fr {
                let o: Vec<_> = selected.iter().map(|(b, _)| outputs_of(outs, *b)).collect();
                dets.push((*i, late_fuse(&o, &weights, late, &selected)?));
            }
            all.push(SetScore {
                cost_ms: set_cost(&branches, &branch_ms),
                map: mean_ap(gt, &dets).unwrap_or(0.0),
                branches,
            });
        }
        all.sort_by(|a, b| {
            b.map
                .total_cmp(&a.map)
                .then(a.cost_ms.total_cmp(&b.cost_ms))
        });
        if let Some(chosen) = choose(&all) {
            table.sets.insert(*ctx, chosen.branches.clone());
        }
        sets.insert(*ctx, all);
    }
    Ok(Training {
        table,
        sets,
        branch_ms,
    })
}

fn outputs_of(
    outs: &[(Branch, Vec<crate::detect::Detection>)],
    b: Branch,
) -> Vec<crate::detect::Detection> {
    outs.iter()
        .find(|o| o.0 == b)
        .map(|o| o.1.clone())
        .unwrap_or_default()
}

/// A set's estimated detection time from the branches' training times.
pub fn set_cost(branches: &[Branch], branch_ms: &[f64; 6]) -> f64 {
    let mut c: f64 = branches.iter().map(|b| branch_ms[b.index()]).sum();
    if branches.contains(&Branch::CameraLidar) && !branches.contains(&Branch::Camera) {
        c += branch_ms[Branch::Camera.index()];
    }
    c
}

/// The cheapest set within [`SET_TOLERANCE`] of the best training mAP (ties: fewer
/// branches, then branch order).
pub fn choose(scores: &[SetScore]) -> Option<&SetScore> {
    let best = scores
        .iter()
        .map(|s| s.map)
        .fold(f64::NEG_INFINITY, f64::max);
    scores
        .iter()
        .filter(|s| s.map >= best - SET_TOLERANCE)
        .min_by(|a, b| {
            a.cost_ms
                .total_cmp(&b.cost_ms)
                .then(a.branches.len().cmp(&b.branches.len()))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(branches: &[Branch], map: f64, cost_ms: f64) -> SetScore {
        SetScore {
            branches: branches.to_vec(),
            map,
            cost_ms,
        }
    }

    #[test]
    fn the_cheapest_set_near_the_best_wins() {
        use Branch::*;
        let v = [
            s(&[Lidar, Radar, Stereo], 0.90, 150.0),
            s(&[Lidar, Radar], 0.897, 2.0),
            s(&[Lidar], 0.80, 1.0),
        ];
        assert_eq!(
            choose(&v).map(|c| c.branches.clone()),
            Some(vec![Lidar, Radar])
        );
        let v = [
            s(&[Lidar, Radar, Stereo], 0.90, 150.0),
            s(&[Lidar], 0.89, 1.0),
        ];
        assert_eq!(choose(&v).map(|c| c.branches.len()), Some(3));
        assert!(choose(&[]).is_none());
    }

    #[test]
    fn camera_lidar_without_the_camera_pays_for_the_background_model() {
        use Branch::*;
        let t = [30.0, 1.0, 1.0, 100.0, 8.0, 2.0];
        assert_eq!(set_cost(&[CameraLidar], &t), 38.0);
        assert_eq!(set_cost(&[Camera, CameraLidar], &t), 38.0);
        assert_eq!(set_cost(&[Lidar, RadarLidar], &t), 3.0);
    }
}
