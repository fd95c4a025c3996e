//! Fleet sampling and the versioned fleet export (`collic-fleet/1`, JSON or CSV).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::{Cluster, ClusterError, ClusterResult, KScore, Method, Normalise, Parameter};

/// Schema tag of [`FleetExport`].
pub const FLEET_SCHEMA: &str = "collic-fleet/1";

/// One sampled occupant parameter set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Occupant {
    /// 1-based number.
    pub occupant: usize,
    /// Cluster it was drawn from.
    pub cluster: usize,
    /// Parameter values, real units, inside the controller bounds.
    pub values: BTreeMap<String, f64>,
}

/// Samples `size` occupants from `result` with a ChaCha8 stream seeded by `seed`.
///
/// Each occupant's cluster is drawn with probability `cluster size / n_sets`;
/// then every parameter is drawn independently from the cluster's triangular
/// fuzzy number (`min`, `mode`, `max`) read as a triangular distribution, and
/// clamped into the controller bounds `[lo, hi]`. A one-member cluster yields
/// that member's values.
pub fn fleet(
    result: &ClusterResult,
    size: usize,
    seed: u64,
) -> Result<Vec<Occupant>, ClusterError> {
    if size == 0 {
        return Err(ClusterError::BadFleetSize {
            reason: "must be at least 1".into(),
        });
    }
    let total: usize = result.clusters.iter().map(|c| c.size).sum();
    if total == 0 {
        return Err(ClusterError::NoPoints);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(size);
    for occupant in 1..=size {
        let mut r = rng.random_range(0..total);
        let mut chosen = &result.clusters[result.clusters.len() - 1];
        for c in &result.clusters {
            if r < c.size {
                chosen = c;
                break;
            }
            r -= c.size;
        }
        let mut values = BTreeMap::new();
        for p in &result.parameters {
            let u: f64 = rng.random();
            let v = chosen
                .fuzzy
                .get(&p.name)
                .map_or(p.lo, |f| f.quantile(u))
                .clamp(p.lo, p.hi);
            values.insert(p.name.clone(), v);
        }
        out.push(Occupant {
            occupant,
            cluster: chosen.index,
            values,
        });
    }
    Ok(out)
}

/// The fleet export: the cluster definitions (a [`ClusterResult`] without its
/// points) plus the sampled occupants. Schema [`FLEET_SCHEMA`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FleetExport {
    /// `collic-fleet/1`.
    pub schema: String,
    /// Controller.
    pub controller: String,
    /// Model id.
    pub model_id: String,
    /// Model version.
    pub model_version: String,
    /// Normalisation used by the clustering.
    pub normalise: Normalise,
    /// Clustering method.
    pub method: Method,
    /// Seed of the clustering.
    pub seed: u64,
    /// Seed of the fleet sampling.
    pub fleet_seed: u64,
    /// Number of sets clustered.
    pub n_sets: usize,
    /// Parameters with units and bounds.
    pub parameters: Vec<Parameter>,
    /// Number of clusters.
    pub k: usize,
    /// Overall silhouette.
    pub silhouette: f64,
    /// Silhouette of each k tried.
    pub k_scores: Vec<KScore>,
    /// Cluster definitions (members, centroids, spread, fuzzy numbers).
    pub clusters: Vec<Cluster>,
    /// Flagged outliers.
    pub outliers: Vec<String>,
    /// Occupants.
    pub fleet: Vec<Occupant>,
}

impl FleetExport {
    /// Samples `size` occupants from `result` (see [`fleet`]) and bundles them.
    pub fn new(result: &ClusterResult, size: usize, seed: u64) -> Result<Self, ClusterError> {
        let fleet = fleet(result, size, seed)?;
        Ok(Self {
            schema: FLEET_SCHEMA.to_string(),
            controller: result.controller.clone(),
            model_id: result.model_id.clone(),
            model_version: result.model_version.clone(),
            normalise: result.normalise,
            method: result.method,
            seed: result.seed,
            fleet_seed: seed,
            n_sets: result.n_sets,
            parameters: result.parameters.clone(),
            k: result.k,
            silhouette: result.silhouette,
            k_scores: result.k_scores.clone(),
            clusters: result.clusters.clone(),
            outliers: result.outliers.clone(),
            fleet,
        })
    }

    /// Pretty JSON text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|_| "{}".into())
    }

    /// CSV: header `occupant,cluster,<name>[<unit>],...` (parameters in the
    /// controller's order), one row per occupant, values with 17 significant
    /// digits (round-trip).
    pub fn to_csv(&self) -> String {
        let mut s = String::from("occupant,cluster");
        for p in &self.parameters {
            let _ = write!(s, ",{}[{}]", p.name, p.unit);
        }
        s.push('\n');
        for o in &self.fleet {
            let _ = write!(s, "{},{}", o.occupant, o.cluster);
            for p in &self.parameters {
                let _ = write!(s, ",{}", o.values.get(&p.name).copied().unwrap_or(f64::NAN));
            }
            s.push('\n');
        }
        s
    }
}
