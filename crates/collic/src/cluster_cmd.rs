//! `collic cluster`: clusters the parameter sets of one controller stored in a
//! collic database and writes the result (`collic-clusters/1`) or a sampled
//! fleet (`collic-fleet/1`, JSON or CSV).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use collic_cluster::{
    dataset_from_sets, Config, FleetExport, KChoice, Method, Normalise, Parameter, SetValues,
};
use collic_store::{ParameterSetQuery, Store};

/// Output format of a fleet.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum FleetFormat {
    /// `collic-fleet/1` JSON.
    Json,
    /// One row per occupant: `occupant,cluster,<name>[<unit>],...`.
    Csv,
}

/// Arguments of `collic cluster`.
#[derive(Args, Debug)]
pub struct ClusterArgs {
    /// The collic SQLite database (as used by `collic serve`).
    #[arg(long)]
    db: PathBuf,
    /// Controller whose parameter sets are clustered (`collic controllers`).
    #[arg(long)]
    controller: String,
    /// Number of clusters: `auto` (best silhouette over --k-min..--k-max) or N.
    #[arg(long, default_value = "auto")]
    k: String,
    /// Smallest k tried with `--k auto`.
    #[arg(long, default_value_t = 2)]
    k_min: usize,
    /// Largest k tried with `--k auto`.
    #[arg(long, default_value_t = 8)]
    k_max: usize,
    /// `kmeans` or `gmm`.
    #[arg(long, default_value = "kmeans")]
    method: String,
    /// `bounds` or `zscore`.
    #[arg(long, default_value = "bounds")]
    normalise: String,
    /// Only sets of this model id.
    #[arg(long)]
    model: Option<String>,
    /// Only sets whose provenance has this tag.
    #[arg(long)]
    tag: Option<String>,
    /// Only sets with a cost at most this.
    #[arg(long)]
    max_cost: Option<f64>,
    /// Seed of the clustering and of the fleet sampling.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Sample this many occupants and write the fleet instead of the clustering.
    #[arg(long)]
    fleet_size: Option<usize>,
    /// Fleet format.
    #[arg(long, value_enum, default_value = "json")]
    format: FleetFormat,
    /// Output file.
    #[arg(short, long)]
    output: PathBuf,
}

/// Largest fleet the CLI samples (as the server's default cap).
const MAX_FLEET: usize = 100_000;

/// Runs `collic cluster`.
pub fn run(a: ClusterArgs) -> Result<ExitCode> {
    let kind = collic_control::registry()
        .into_iter()
        .map(|(k, _)| k)
        .find(|k| k.name() == a.controller);
    let Some(kind) = kind else {
        bail!(
            "--controller: unknown controller `{}` (see `collic controllers`)",
            a.controller
        );
    };
    let parameters: Vec<Parameter> = collic_control::schema(kind)
        .into_iter()
        .map(|p| Parameter::new(p.name, p.unit, p.min, p.max))
        .collect();
    let k = if a.k == "auto" {
        KChoice::Auto {
            min: a.k_min,
            max: a.k_max,
        }
    } else {
        KChoice::Fixed(
            a.k.parse()
                .with_context(|| format!("--k: `{}` is neither auto nor an integer", a.k))?,
        )
    };
    let Some(method) = Method::parse(&a.method) else {
        bail!("--method: must be kmeans or gmm, found `{}`", a.method);
    };
    let Some(normalise) = Normalise::parse(&a.normalise) else {
        bail!(
            "--normalise: must be bounds or zscore, found `{}`",
            a.normalise
        );
    };
    if let Some(n) = a.fleet_size {
        if !(1..=MAX_FLEET).contains(&n) {
            bail!("--fleet-size: must be in 1..={MAX_FLEET}, found {n}");
        }
    }
    if !a.db.exists() {
        bail!("--db: {} does not exist", a.db.display());
    }
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("tokio runtime")?;
    let sets = rt.block_on(async {
        let store = Store::open(&a.db).await?;
        store
            .parameter_sets_matching(&ParameterSetQuery {
                controller: a.controller.clone(),
                model: a.model.clone(),
                tag: a.tag.clone(),
                max_cost: a.max_cost,
                ..Default::default()
            })
            .await
    })?;
    let stored: Vec<SetValues> = sets
        .iter()
        .map(|s| SetValues {
            pset_id: s.id.clone(),
            subject_id: s.subject_id.clone(),
            model_id: s.model_id.clone(),
            model_version: s.model_version.clone(),
            values: s
                .parameters
                .as_object()
                .into_iter()
                .flatten()
                .filter_map(|(k, v)| v.as_f64().map(|x| (k.clone(), x)))
                .collect(),
        })
        .collect();
    let (data, skipped) = dataset_from_sets(&a.controller, &parameters, &stored);
    if data.points.is_empty() || data.parameters.is_empty() {
        bail!(
            "--controller: no parameter sets of `{}` with its parameters in {}",
            a.controller,
            a.db.display()
        );
    }
    if !skipped.is_empty() {
        eprintln!(
            "left out {} sets lacking a parameter: {skipped:?}",
            skipped.len()
        );
    }
    let config = Config {
        k,
        method,
        normalise,
        seed: a.seed,
    };
    let result = collic_cluster::cluster(&data, &config).map_err(|e| anyhow::anyhow!("{e}"))?;
    let text = match a.fleet_size {
        None => serde_json::to_string_pretty(&result)?,
        Some(n) => {
            let export =
                FleetExport::new(&result, n, a.seed).map_err(|e| anyhow::anyhow!("{e}"))?;
            match a.format {
                FleetFormat::Json => export.to_json(),
                FleetFormat::Csv => export.to_csv(),
            }
        }
    };
    std::fs::write(&a.output, text).with_context(|| format!("writing {}", a.output.display()))?;
    eprintln!(
        "{} sets of {}: k = {} (silhouette {:.3}), sizes {:?}, {} outliers -> {}",
        result.n_sets,
        a.controller,
        result.k,
        result.silhouette,
        result.clusters.iter().map(|c| c.size).collect::<Vec<_>>(),
        result.outliers.len(),
        a.output.display()
    );
    Ok(ExitCode::SUCCESS)
}
