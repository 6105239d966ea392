//! `roadctx query --similar-to CONTEXT`: a context compared with the knowledge base of
//! predefined contexts (the paper's §4.2.6), the three most similar with their similarity.
//! CONTEXT is `weather=rain,light=night,location=urban[,objects=N]` (any subset), or one frame
//! of a scene folder (`SCENE/image_2/000012.png` or `SCENE/000012`), whose context γ estimates
//! and whose accepted objects are counted by the pipeline.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use roadctx_fusion::context::{ContextQuery, KnowledgeBase};
use roadctx_fusion::pipeline::{Pipeline, PipelineConfig, Scene};
use serde_json::json;

/// How many similar contexts are printed.
pub const TOP: usize = 3;

/// A scene frame named by `SCENE/image_2/NNNNNN.png` or `SCENE/NNNNNN`: the scene and index.
fn scene_frame(spec: &str) -> Option<(PathBuf, usize)> {
    let p = Path::new(spec);
    let stem = p.file_stem()?.to_str()?;
    let index: usize = stem.parse().ok()?;
    let parent = p.parent()?;
    let scene = if parent.file_name().is_some_and(|n| n == "image_2") {
        parent.parent()?.to_path_buf()
    } else {
        parent.to_path_buf()
    };
    Some((scene, index))
}

/// The query a `--similar-to` value stands for, with a line saying where it came from.
fn resolve(spec: &str) -> anyhow::Result<(ContextQuery, String)> {
    if spec.contains('=') {
        let q = ContextQuery::parse(spec).with_context(|| format!("`--similar-to {spec}`"))?;
        return Ok((q, "given".into()));
    }
    let Some((dir, i)) = scene_frame(spec) else {
        anyhow::bail!(
            "`--similar-to {spec}`: expected key=value pairs such as `weather=rain,light=night,location=urban`, or a scene frame such as `scene/image_2/000012.png`"
        );
    };
    let scene = Scene::open(&dir).with_context(|| format!("`--similar-to {spec}`"))?;
    let mut p = Pipeline::new(scene, PipelineConfig::default());
    let r = p
        .frame(i)
        .with_context(|| format!("`--similar-to {spec}`"))?;
    let q = ContextQuery::from_estimate(&r.estimate, r.fused.objects.len());
    Ok((
        q,
        format!(
            "frame {i} of `{}` (γ confidence {:.2})",
            dir.display(),
            r.estimate.confidence()
        ),
    ))
}

fn name<T: serde::Serialize>(v: &Option<T>) -> String {
    v.as_ref()
        .and_then(|x| serde_json::to_value(x).ok())
        .and_then(|x| x.as_str().map(str::to_string))
        .unwrap_or_else(|| "any".into())
}

/// Prints the top [`TOP`] contexts of the built-in knowledge base for `spec`.
pub fn run(spec: &str, json_out: bool) -> anyhow::Result<i32> {
    let (q, from) = resolve(spec)?;
    let kb = KnowledgeBase::builtin();
    let top = kb.top_k_query(&q, TOP);
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    if json_out {
        let v = json!({
            "context": q,
            "from": from,
            "similar": top
                .iter()
                .map(|(n, s)| json!({"name": n, "similarity": s}))
                .collect::<Vec<_>>(),
        });
        writeln!(out, "{v}")?;
    } else {
        writeln!(
            out,
            "context ({from}): weather={} light={} location={} objects={}",
            name(&q.weather),
            name(&q.light),
            name(&q.road),
            q.objects.map_or_else(|| "any".into(), |n| n.to_string())
        )?;
        for (k, (n, s)) in top.iter().enumerate() {
            writeln!(out, "{}. {n:<28} {s:.3}", k + 1)?;
        }
    }
    out.flush()?;
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_paths_name_the_scene_and_index() {
        assert_eq!(
            scene_frame("d/scene/image_2/000012.png"),
            Some((PathBuf::from("d/scene"), 12))
        );
        assert_eq!(
            scene_frame("d/scene/000003"),
            Some((PathBuf::from("d/scene"), 3))
        );
        assert_eq!(scene_frame("d/scene/abc"), None);
        assert!(resolve("nonsense").is_err());
    }
}
