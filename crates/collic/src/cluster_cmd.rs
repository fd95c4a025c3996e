//! `collic cluster`: clusters the parameter sets of one controller stored in a
//! collic database and writes the result (`collic-clusters/1`) or a sampled
//! fleet (`collic-fleet/2` JSON or CSV, or an LS-DYNA / collic occupant archive).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use collic_cluster::{
    dataset_from_sets, ClusterRunRef, Config, FleetExport, FleetOptions, Format, KChoice,
    LsDynaOptions, Method, Normalise, Parameter, Provenance, Sampling, SetValues, Support,
};
use collic_store::{ParameterSetQuery, Store};

/// Output format of a fleet.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum FleetFormat {
    /// `collic-fleet/2` JSON.
    Json,
    /// One row per occupant: `occupant,cluster,<name>[<unit>],...`.
    Csv,
    /// Zip of LS-DYNA keyword includes (`*PARAMETER` cards), `index.csv`, `fleet.json`.
    Lsdyna,
    /// Zip of `collic-occupant/1` files (`collic simulate --occupant`, `collic fleet simulate`).
    Collic,
}

impl From<FleetFormat> for Format {
    fn from(f: FleetFormat) -> Self {
        match f {
            FleetFormat::Json => Format::Json,
            FleetFormat::Csv => Format::Csv,
            FleetFormat::Lsdyna => Format::Lsdyna,
            FleetFormat::Collic => Format::Collic,
        }
    }
}

/// Within-cluster sampling of a fleet.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum SamplingArg {
    /// Gaussian copula on the members' ranks (keeps correlations).
    Copula,
    /// Each parameter independently.
    Independent,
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
    /// Within-cluster sampling of the fleet.
    #[arg(long, value_enum, default_value = "copula")]
    sampling: SamplingArg,
    /// Support of the fuzzy numbers sampled: `minmax` or a robust `p05-p95`.
    #[arg(long, default_value = "minmax")]
    support: String,
    /// LS-DYNA parameter-name prefix (with --format lsdyna).
    #[arg(long, default_value = "")]
    lsdyna_prefix: String,
    /// Explicit LS-DYNA names `param:NAME,...` (with --format lsdyna).
    #[arg(long, default_value = "")]
    lsdyna_names: String,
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
    let format = Format::from(a.format);
    let max = format.max_occupants().unwrap_or(MAX_FLEET).min(MAX_FLEET);
    if let Some(n) = a.fleet_size {
        if !(1..=max).contains(&n) {
            bail!(
                "--fleet-size: must be in 1..={max} for --format {}, found {n}",
                format.as_str()
            );
        }
    }
    let Some(support) = Support::parse(&a.support) else {
        bail!(
            "--support: must be minmax or pLO-pHI (p05-p95), found `{}`",
            a.support
        );
    };
    let lsdyna = LsDynaOptions {
        prefix: a.lsdyna_prefix.clone(),
        names: collic_cluster::formats::parse_name_map(&a.lsdyna_names)
            .map_err(|e| anyhow::anyhow!("--{e}"))?,
    };
    if !a.db.exists() {
        bail!("--db: {} does not exist", a.db.display());
    }
    let sets = crate::store_cmd::block_on(async {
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
    })??;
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
    let bytes = match a.fleet_size {
        None => serde_json::to_string_pretty(&result)?.into_bytes(),
        Some(n) => {
            let provenance = Provenance {
                collic_version: env!("CARGO_PKG_VERSION").to_string(),
                cluster_run: ClusterRunRef {
                    id: None,
                    created_at: None,
                    config: serde_json::json!({
                        "db": a.db.display().to_string(),
                        "controller": a.controller,
                        "k": a.k, "k_min": a.k_min, "k_max": a.k_max,
                        "method": method.as_str(), "normalise": normalise.as_str(),
                        "seed": a.seed,
                        "filter": {"model": a.model, "tag": a.tag, "max_cost": a.max_cost},
                        "input_sets": data.points.iter().map(|p| p.pset_id.as_str()).collect::<Vec<_>>(),
                    }),
                },
            };
            let opts = FleetOptions {
                size: n,
                seed: a.seed,
                sampling: match a.sampling {
                    SamplingArg::Copula => Sampling::Copula,
                    SamplingArg::Independent => Sampling::Independent,
                },
                support,
            };
            let export = FleetExport::build(&result, &opts, provenance)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            match format {
                Format::Json => export.to_json().into_bytes(),
                Format::Csv => export.to_csv().into_bytes(),
                Format::Lsdyna => collic_cluster::formats::lsdyna_archive(&export, &lsdyna)
                    .map_err(|e| anyhow::anyhow!("--{e}"))?,
                Format::Collic => collic_cluster::formats::collic_archive(&export)
                    .map_err(|e| anyhow::anyhow!("{e}"))?,
            }
        }
    };
    std::fs::write(&a.output, bytes).with_context(|| format!("writing {}", a.output.display()))?;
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
