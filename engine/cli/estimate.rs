//! `roadctx estimate wls|ci|kalman`: measurement-level estimation from files, through
//! `roadctx_fusion::estimate` (WLS / BLUE, covariance intersection, Kalman filter).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Subcommand;
use roadctx_fusion::estimate::{
    covariance_intersection, wls_batch, CiCriterion, DMatrix, DVector, Estimate, KalmanFilter,
    Measurement,
};
use roadctx_fusion::records::{parse_csv, Table};
use serde::Deserialize;
use serde_json::json;

/// Estimate a state from measurements.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: EstimateCommand,
}

/// The estimators.
#[derive(Subcommand)]
pub enum EstimateCommand {
    /// Weighted least squares / BLUE over one or more sensors (JSON, or CSV rows).
    Wls(WlsArgs),
    /// Covariance intersection of two estimates whose correlation is unknown.
    Ci(CiArgs),
    /// A linear Kalman filter over a series of measurements.
    Kalman(KalmanArgs),
}

/// `ŷ = (Σ ZᵢᵀRᵢ⁻¹Zᵢ)⁻¹ Σ ZᵢᵀRᵢ⁻¹xᵢ` and its covariance `(Σ ZᵢᵀRᵢ⁻¹Zᵢ)⁻¹`.
///
/// JSON input: `{"sensors": [{"z": [[…], …], "r": [[…], …], "x": […]}, …], "state": [names]}`,
/// one entry per sensor: its measurement matrix Z (n_x × n_y), noise covariance R (n_x × n_x,
/// symmetric positive definite) and measured values x (n_x); `state` (optional) names the
/// n_y components. CSV input (a `.csv` file): one scalar measurement per row, independent
/// noise: a column `x` (the value), a column `var` (its noise variance) or `sd` (its standard
/// deviation), and one column per state component holding that row of Z, e.g.
/// `east,north,var,x`. Output: `{"state", "mean", "cov"}` as JSON.
#[derive(clap::Args)]
pub struct WlsArgs {
    /// Input file (`.csv` or JSON).
    input: PathBuf,
    /// Write the JSON here instead of stdout.
    #[arg(short = 'o', long)]
    output: Option<PathBuf>,
}

/// `P⁻¹ = ωPa⁻¹ + (1−ω)Pb⁻¹`, `x = P(ωPa⁻¹a + (1−ω)Pb⁻¹b)` (Julier & Uhlmann 1997).
///
/// Input: `{"a": {"mean": […], "cov": [[…], …]}, "b": {"mean": […], "cov": [[…], …]}}`.
/// Output: `{"criterion", "omega", "mean", "cov"}`; ω is the weight of `a`.
#[derive(clap::Args)]
pub struct CiArgs {
    /// Input JSON.
    input: PathBuf,
    /// How ω is chosen: minimise trace(P) or det(P) (to the last bit of ω), or Niehsen's
    /// closed form `tr(Pb)/(tr(Pa)+tr(Pb))`.
    #[arg(long, value_enum, default_value_t = Criterion::Trace)]
    criterion: Criterion,
    /// Write the JSON here instead of stdout.
    #[arg(short = 'o', long)]
    output: Option<PathBuf>,
}

/// Covariance-intersection criteria.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Criterion {
    /// Minimise trace(P).
    Trace,
    /// Minimise det(P).
    Det,
    /// Closed form.
    Fast,
}

/// `x' = Fx + w`, `z = Hx + v`, FilterPy's conventions: each step predicts, then updates with
/// its measurement (Joseph form); a step without one only predicts.
///
/// Model JSON: `{"f", "q", "h", "r", "x0", "p0"}` (F, Q, P0 n×n, H m×n, R m×m, x0 n) and the
/// measurements `"z": [[…], null, …]` (`null`: no measurement at that step), or
/// `--measurements FILE.csv`: a header naming the m components, one row per step, a row of
/// empty cells (`""` for one column) for a step without a measurement. Output:
/// `{"steps": [{"step", "updated", "mean", "cov"}, …]}`, the state after each step.
#[derive(clap::Args)]
pub struct KalmanArgs {
    /// Model JSON.
    model: PathBuf,
    /// Measurements as CSV (instead of the model's `z`).
    #[arg(long)]
    measurements: Option<PathBuf>,
    /// Write the JSON here instead of stdout.
    #[arg(short = 'o', long)]
    output: Option<PathBuf>,
}

/// Runs the chosen estimator.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let (doc, output) = match a.command {
        EstimateCommand::Wls(w) => (wls(&w.input)?, w.output),
        EstimateCommand::Ci(c) => (ci(&c.input, c.criterion)?, c.output),
        EstimateCommand::Kalman(k) => (kalman(&k.model, k.measurements.as_deref())?, k.output),
    };
    let text = serde_json::to_string_pretty(&doc)?;
    match &output {
        Some(p) => std::fs::write(p, text + "\n")
            .with_context(|| format!("cannot write `{}`", p.display()))?,
        None => println!("{text}"),
    }
    Ok(0)
}

fn read(path: &Path) -> anyhow::Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read `{}`", path.display()))
}

fn parse_json<T: serde::de::DeserializeOwned>(path: &Path, shape: &str) -> anyhow::Result<T> {
    serde_json::from_str(&read(path)?)
        .with_context(|| format!("`{}`: expected {shape}", path.display()))
}

/// A row-major matrix from JSON rows, refusing ragged rows.
fn matrix(path: &Path, what: &str, rows: &[Vec<f64>]) -> anyhow::Result<DMatrix<f64>> {
    let ncols = rows.first().map_or(0, Vec::len);
    if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != ncols) {
        bail!(
            "`{}`: {what}: row {i} has {} numbers, row 0 has {ncols}; expected a rectangular matrix",
            path.display(),
            r.len()
        );
    }
    Ok(DMatrix::from_fn(rows.len(), ncols, |i, j| rows[i][j]))
}

fn estimate_json(e: &Estimate) -> (Vec<f64>, Vec<Vec<f64>>) {
    let mean = e.mean.iter().copied().collect();
    let cov = (0..e.cov.nrows())
        .map(|i| (0..e.cov.ncols()).map(|j| e.cov[(i, j)]).collect())
        .collect();
    (mean, cov)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WlsFile {
    sensors: Vec<SensorJson>,
    #[serde(default)]
    state: Option<Vec<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SensorJson {
    z: Vec<Vec<f64>>,
    r: Vec<Vec<f64>>,
    x: Vec<f64>,
}

fn wls(path: &Path) -> anyhow::Result<serde_json::Value> {
    let name = path.display();
    let csv = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    let (measurements, state) = if csv {
        wls_csv(&parse_csv(&read(path)?, path)?)?
    } else {
        let f: WlsFile = parse_json(
            path,
            "{\"sensors\": [{\"z\": [[…]], \"r\": [[…]], \"x\": […]}, …]}",
        )?;
        let mut ms = Vec::with_capacity(f.sensors.len());
        for (i, s) in f.sensors.iter().enumerate() {
            ms.push(Measurement {
                z: matrix(path, &format!("`z` of sensor {i}"), &s.z)?,
                r: matrix(path, &format!("`r` of sensor {i}"), &s.r)?,
                x: DVector::from_column_slice(&s.x),
            });
        }
        (ms, f.state)
    };
    let e = wls_batch(&measurements).with_context(|| format!("`{name}`"))?;
    if let Some(s) = &state {
        if s.len() != e.mean.len() {
            bail!(
                "`{name}`: {} state names for {} state components",
                s.len(),
                e.mean.len()
            );
        }
    }
    let (mean, cov) = estimate_json(&e);
    Ok(json!({"state": state, "mean": mean, "cov": cov}))
}

/// One scalar measurement per row: `x`, `var` or `sd`, and the state columns (a row of Z).
fn wls_csv(t: &Table) -> anyhow::Result<(Vec<Measurement>, Option<Vec<String>>)> {
    let name = t.path.display();
    let col = |n: &str| t.header.iter().position(|h| h.eq_ignore_ascii_case(n));
    let Some(ix) = col("x") else {
        bail!("`{name}`: no `x` column; expected `x`, `var` or `sd`, and one column per state component");
    };
    let (inoise, sd) = match (col("var"), col("sd")) {
        (Some(v), None) => (v, false),
        (None, Some(s)) => (s, true),
        _ => bail!(
            "`{name}`: expected one noise column, `var` (variance) or `sd` (standard deviation)"
        ),
    };
    let state: Vec<usize> = (0..t.header.len())
        .filter(|&c| c != ix && c != inoise)
        .collect();
    if state.is_empty() {
        bail!("`{name}`: no state column; expected one column per state component beside `x` and `{}`", t.header[inoise]);
    }
    let n = t.rows.len();
    let mut z = DMatrix::zeros(n, state.len());
    let mut r = DMatrix::zeros(n, n);
    let mut x = DVector::zeros(n);
    for (i, row) in t.rows.iter().enumerate() {
        let num = |c: usize| -> anyhow::Result<f64> {
            row[c]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .with_context(|| {
                    format!(
                        "`{name}`:{}: column `{}`: expected a number, found `{}`",
                        t.lines[i], t.header[c], row[c]
                    )
                })
        };
        for (k, &c) in state.iter().enumerate() {
            z[(i, k)] = num(c)?;
        }
        let noise = num(inoise)?;
        if noise <= 0.0 {
            bail!(
                "`{name}`:{}: column `{}`: expected a number above 0, found `{}`",
                t.lines[i],
                t.header[inoise],
                row[inoise]
            );
        }
        r[(i, i)] = if sd { noise * noise } else { noise };
        x[i] = num(ix)?;
    }
    let names = state.iter().map(|&c| t.header[c].clone()).collect();
    Ok((vec![Measurement { z, r, x }], Some(names)))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CiFile {
    a: EstimateJson,
    b: EstimateJson,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct EstimateJson {
    mean: Vec<f64>,
    cov: Vec<Vec<f64>>,
}

fn ci(path: &Path, criterion: Criterion) -> anyhow::Result<serde_json::Value> {
    let f: CiFile = parse_json(
        path,
        "{\"a\": {\"mean\": […], \"cov\": [[…]]}, \"b\": {\"mean\": […], \"cov\": [[…]]}}",
    )?;
    let est = |e: &EstimateJson, what: &str| -> anyhow::Result<Estimate> {
        Ok(Estimate {
            mean: DVector::from_column_slice(&e.mean),
            cov: matrix(path, what, &e.cov)?,
        })
    };
    let (a, b) = (est(&f.a, "`a.cov`")?, est(&f.b, "`b.cov`")?);
    let (crit, label) = match criterion {
        Criterion::Trace => (CiCriterion::Trace, "trace"),
        Criterion::Det => (CiCriterion::Determinant, "det"),
        Criterion::Fast => (CiCriterion::Fast, "fast"),
    };
    let r =
        covariance_intersection(&a, &b, crit).with_context(|| format!("`{}`", path.display()))?;
    let (mean, cov) = estimate_json(&r.estimate);
    Ok(json!({"criterion": label, "omega": r.omega, "mean": mean, "cov": cov}))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct KalmanFile {
    f: Vec<Vec<f64>>,
    q: Vec<Vec<f64>>,
    h: Vec<Vec<f64>>,
    r: Vec<Vec<f64>>,
    x0: Vec<f64>,
    p0: Vec<Vec<f64>>,
    #[serde(default)]
    z: Option<Vec<Option<Vec<f64>>>>,
}

/// The measurement series of a CSV file: one row per step, all cells empty for none.
fn measurements_csv(t: &Table) -> anyhow::Result<Vec<Option<Vec<f64>>>> {
    let name = t.path.display();
    let mut out = Vec::with_capacity(t.rows.len());
    for (i, row) in t.rows.iter().enumerate() {
        if row.iter().all(String::is_empty) {
            out.push(None);
            continue;
        }
        let mut z = Vec::with_capacity(row.len());
        for (c, cell) in row.iter().enumerate() {
            let v = cell.parse::<f64>().ok().filter(|v| v.is_finite());
            z.push(v.with_context(|| {
                format!(
                    "`{name}`:{}: column `{}`: expected a number (or every cell of the row empty for a step without a measurement), found `{cell}`",
                    t.lines[i], t.header[c]
                )
            })?);
        }
        out.push(Some(z));
    }
    Ok(out)
}

fn kalman(model: &Path, measurements: Option<&Path>) -> anyhow::Result<serde_json::Value> {
    let name = model.display();
    let m: KalmanFile = parse_json(
        model,
        "{\"f\": [[…]], \"q\": [[…]], \"h\": [[…]], \"r\": [[…]], \"x0\": […], \"p0\": [[…]], \"z\": [[…], null, …]}",
    )?;
    let mut kf = KalmanFilter::new(
        DVector::from_column_slice(&m.x0),
        matrix(model, "`p0`", &m.p0)?,
        matrix(model, "`f`", &m.f)?,
        matrix(model, "`q`", &m.q)?,
        matrix(model, "`h`", &m.h)?,
        matrix(model, "`r`", &m.r)?,
    )
    .with_context(|| format!("`{name}`"))?;
    let (zs, source) = match (measurements, m.z) {
        (Some(p), _) => (
            measurements_csv(&parse_csv(&read(p)?, p)?)?,
            p.to_path_buf(),
        ),
        (None, Some(z)) => (z, model.to_path_buf()),
        (None, None) => {
            bail!("`{name}`: no measurements; expected a `z` list or `--measurements FILE.csv`")
        }
    };
    let mut steps = Vec::with_capacity(zs.len());
    for (i, z) in zs.iter().enumerate() {
        kf.predict();
        if let Some(z) = z {
            kf.update(&DVector::from_column_slice(z)).with_context(|| {
                format!("`{}`: measurement {} (step {})", source.display(), i, i + 1)
            })?;
        }
        let e = Estimate {
            mean: kf.x.clone(),
            cov: kf.p.clone(),
        };
        let (mean, cov) = estimate_json(&e);
        steps.push(json!({"step": i + 1, "updated": z.is_some(), "mean": mean, "cov": cov}));
    }
    Ok(json!({ "steps": steps }))
}
