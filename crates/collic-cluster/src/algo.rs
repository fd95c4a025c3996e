//! k-means++ / Lloyd, diagonal Gaussian mixture EM, silhouettes, adjusted Rand index.
//!
//! Written here rather than taken from `linfa-clustering`: linfa brings
//! `ndarray` (and its own `ndarray-linalg`/BLAS choices) into a workspace built
//! on `nalgebra`, and its k-means++ seeding and restarts are not exposed
//! enough to guarantee bit-for-bit reproducibility from our seed across
//! versions. The algorithms are short, and their tests are in this crate.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{Point, N_INIT};

pub(crate) fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

pub(crate) fn dist(a: &[f64], b: &[f64]) -> f64 {
    dist2(a, b).sqrt()
}

pub(crate) struct KMeans {
    pub labels: Vec<usize>,
    pub centres: Vec<Vec<f64>>,
    pub inertia: f64,
}

fn seed_plus_plus(x: &[Vec<f64>], k: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
    let n = x.len();
    let mut centres = vec![x[rng.random_range(0..n)].clone()];
    let mut d2: Vec<f64> = x.iter().map(|p| dist2(p, &centres[0])).collect();
    while centres.len() < k {
        let total: f64 = d2.iter().sum();
        let pick = if total <= 0.0 {
            rng.random_range(0..n)
        } else {
            let mut r = rng.random::<f64>() * total;
            let mut chosen = n - 1;
            for (i, &w) in d2.iter().enumerate() {
                if r < w {
                    chosen = i;
                    break;
                }
                r -= w;
            }
            chosen
        };
        let c = x[pick].clone();
        for (i, p) in x.iter().enumerate() {
            d2[i] = d2[i].min(dist2(p, &c));
        }
        centres.push(c);
    }
    centres
}

fn lloyd(x: &[Vec<f64>], mut centres: Vec<Vec<f64>>) -> KMeans {
    let n = x.len();
    let d = x[0].len();
    let k = centres.len();
    let mut labels = vec![usize::MAX; n];
    for _ in 0..300 {
        let mut changed = false;
        for (i, p) in x.iter().enumerate() {
            let mut best = (0, f64::INFINITY);
            for (c, centre) in centres.iter().enumerate() {
                let v = dist2(p, centre);
                if v < best.1 {
                    best = (c, v);
                }
            }
            if labels[i] != best.0 {
                labels[i] = best.0;
                changed = true;
            }
        }
        let mut sums = vec![vec![0.0; d]; k];
        let mut counts = vec![0usize; k];
        for (i, p) in x.iter().enumerate() {
            counts[labels[i]] += 1;
            for j in 0..d {
                sums[labels[i]][j] += p[j];
            }
        }
        for c in 0..k {
            if counts[c] == 0 {
                // Empty cluster: move it to the point farthest from its centre.
                let far = (0..n)
                    .max_by(|&a, &b| {
                        dist2(&x[a], &centres[labels[a]])
                            .total_cmp(&dist2(&x[b], &centres[labels[b]]))
                    })
                    .unwrap_or(0);
                centres[c] = x[far].clone();
                labels[far] = c;
                changed = true;
            } else {
                for j in 0..d {
                    centres[c][j] = sums[c][j] / counts[c] as f64;
                }
            }
        }
        if !changed {
            break;
        }
    }
    let inertia = x
        .iter()
        .zip(&labels)
        .map(|(p, &c)| dist2(p, &centres[c]))
        .sum();
    KMeans {
        labels,
        centres,
        inertia,
    }
}

/// Best of [`N_INIT`] seeded k-means++ / Lloyd runs.
pub(crate) fn kmeans(x: &[Vec<f64>], k: usize, seed: u64) -> KMeans {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut best: Option<KMeans> = None;
    for _ in 0..N_INIT {
        let run = lloyd(x, seed_plus_plus(x, k, &mut rng));
        if best
            .as_ref()
            .is_none_or(|b| run.inertia < b.inertia - 1e-12)
        {
            best = Some(run);
        }
    }
    best.unwrap_or(KMeans {
        labels: vec![0; x.len()],
        centres: Vec::new(),
        inertia: 0.0,
    })
}

/// Diagonal-covariance Gaussian mixture by EM, started from k-means; returns
/// the most probable component per point.
pub(crate) fn gmm(x: &[Vec<f64>], k: usize, seed: u64) -> Vec<usize> {
    const REG: f64 = 1e-6;
    let n = x.len();
    let d = x[0].len();
    let init = kmeans(x, k, seed);
    let mut means = init.centres.clone();
    let mut vars = vec![vec![0.0; d]; k];
    let mut weights = vec![0.0; k];
    let mut resp = vec![vec![0.0; k]; n];
    for (i, &c) in init.labels.iter().enumerate() {
        resp[i][c] = 1.0;
    }
    let m_step = |resp: &[Vec<f64>],
                  means: &mut Vec<Vec<f64>>,
                  vars: &mut Vec<Vec<f64>>,
                  weights: &mut Vec<f64>| {
        for c in 0..k {
            let nk: f64 = resp.iter().map(|r| r[c]).sum::<f64>() + 1e-12;
            weights[c] = nk / n as f64;
            for j in 0..d {
                means[c][j] = resp.iter().zip(x).map(|(r, p)| r[c] * p[j]).sum::<f64>() / nk;
                vars[c][j] = resp
                    .iter()
                    .zip(x)
                    .map(|(r, p)| r[c] * (p[j] - means[c][j]).powi(2))
                    .sum::<f64>()
                    / nk
                    + REG;
            }
        }
    };
    m_step(&resp, &mut means, &mut vars, &mut weights);
    let mut last = f64::NEG_INFINITY;
    for _ in 0..200 {
        let mut ll = 0.0;
        for (i, p) in x.iter().enumerate() {
            let logs: Vec<f64> = (0..k)
                .map(|c| {
                    let mut l = weights[c].max(1e-300).ln();
                    for j in 0..d {
                        l -= 0.5
                            * ((2.0 * std::f64::consts::PI * vars[c][j]).ln()
                                + (p[j] - means[c][j]).powi(2) / vars[c][j]);
                    }
                    l
                })
                .collect();
            let m = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let s: f64 = logs.iter().map(|l| (l - m).exp()).sum();
            ll += m + s.ln();
            for c in 0..k {
                resp[i][c] = (logs[c] - m).exp() / s;
            }
        }
        m_step(&resp, &mut means, &mut vars, &mut weights);
        if (ll - last).abs() <= 1e-9 * ll.abs().max(1.0) {
            break;
        }
        last = ll;
    }
    resp.iter()
        .map(|r| {
            (0..k)
                .max_by(|&a, &b| r[a].total_cmp(&r[b]).then(b.cmp(&a)))
                .unwrap_or(0)
        })
        .collect()
}

/// Renumbers labels to `0..k_eff` (dropping empty ones) in order of first use.
pub(crate) fn compact_labels(labels: &[usize]) -> (Vec<usize>, usize) {
    let mut map = std::collections::HashMap::new();
    let out = labels
        .iter()
        .map(|&l| {
            let next = map.len();
            *map.entry(l).or_insert(next)
        })
        .collect();
    (out, map.len())
}

/// Renumbers clusters: larger first, ties by the smallest member (points are sorted by id).
pub(crate) fn canonical_labels(labels: &[usize], points: &[Point]) -> Vec<usize> {
    let k = labels.iter().copied().max().map_or(0, |m| m + 1);
    let mut info: Vec<(usize, usize, usize)> = (0..k)
        .map(|c| {
            let size = labels.iter().filter(|&&l| l == c).count();
            let first = labels.iter().position(|&l| l == c).unwrap_or(usize::MAX);
            (c, size, first)
        })
        .collect();
    debug_assert!(points.windows(2).all(|w| w[0].pset_id <= w[1].pset_id));
    info.sort_by(|a, b| b.1.cmp(&a.1).then(a.2.cmp(&b.2)));
    let mut new = vec![0; k];
    for (rank, (c, _, _)) in info.iter().enumerate() {
        new[*c] = rank;
    }
    labels.iter().map(|&l| new[l]).collect()
}

/// Silhouette of every point (Euclidean distances): `(b - a) / max(a, b)` with
/// `a` the mean distance to its own cluster and `b` the smallest mean distance
/// to another cluster; 0 for a member of a singleton cluster. Needs at least
/// two clusters (else all 0).
pub fn silhouette_samples(x: &[Vec<f64>], labels: &[usize]) -> Vec<f64> {
    let n = x.len();
    let k = labels.iter().copied().max().map_or(0, |m| m + 1);
    let mut counts = vec![0usize; k];
    for &l in labels {
        counts[l] += 1;
    }
    if counts.iter().filter(|&&c| c > 0).count() < 2 {
        return vec![0.0; n];
    }
    let mut out = vec![0.0; n];
    let mut sums = vec![0.0; k];
    for i in 0..n {
        sums.iter_mut().for_each(|s| *s = 0.0);
        for j in 0..n {
            if i != j {
                sums[labels[j]] += dist(&x[i], &x[j]);
            }
        }
        let own = labels[i];
        if counts[own] <= 1 {
            continue;
        }
        let a = sums[own] / (counts[own] - 1) as f64;
        let b = (0..k)
            .filter(|&c| c != own && counts[c] > 0)
            .map(|c| sums[c] / counts[c] as f64)
            .fold(f64::INFINITY, f64::min);
        let m = a.max(b);
        out[i] = if m > 0.0 { (b - a) / m } else { 0.0 };
    }
    out
}

/// Adjusted Rand index (Hubert-Arabie) of two labelings of the same points:
/// 1 for identical partitions (up to renaming), about 0 for random ones.
/// Returns 1 when both put every point in one cluster (or there are < 2 points).
pub fn adjusted_rand_index(a: &[usize], b: &[usize]) -> f64 {
    let n = a.len().min(b.len());
    if n < 2 {
        return 1.0;
    }
    let ka = a[..n].iter().copied().max().unwrap_or(0) + 1;
    let kb = b[..n].iter().copied().max().unwrap_or(0) + 1;
    let mut table = vec![vec![0u64; kb]; ka];
    for i in 0..n {
        table[a[i]][b[i]] += 1;
    }
    let c2 = |x: u64| (x * x.saturating_sub(1)) as f64 / 2.0;
    let sum_ij: f64 = table.iter().flatten().map(|&v| c2(v)).sum();
    let sum_a: f64 = table.iter().map(|r| c2(r.iter().sum())).sum();
    let sum_b: f64 = (0..kb).map(|j| c2(table.iter().map(|r| r[j]).sum())).sum();
    let total = c2(n as u64);
    let expected = sum_a * sum_b / total;
    let max = 0.5 * (sum_a + sum_b);
    if (max - expected).abs() < 1e-12 {
        return 1.0;
    }
    (sum_ij - expected) / (max - expected)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ari_known_values() {
        assert_eq!(adjusted_rand_index(&[0, 0, 1, 1], &[1, 1, 0, 0]), 1.0);
        // sklearn: adjusted_rand_score([0,0,1,1],[0,0,1,2]) = 0.5714285714
        let v = adjusted_rand_index(&[0, 0, 1, 1], &[0, 0, 1, 2]);
        assert!((v - 0.571_428_571_4).abs() < 1e-9, "{v}");
        // sklearn: adjusted_rand_score([0,0,0,1,1,1],[0,1,0,1,0,1]) = -0.25 (approx)
        let v = adjusted_rand_index(&[0, 0, 0, 1, 1, 1], &[0, 1, 0, 1, 0, 1]);
        assert!(v < 0.0, "{v}");
    }

    #[test]
    fn silhouette_of_two_tight_pairs() {
        let x = vec![vec![0.0], vec![0.1], vec![10.0], vec![10.1]];
        let s = silhouette_samples(&x, &[0, 0, 1, 1]);
        assert!(s.iter().all(|&v| v > 0.98), "{s:?}");
        let bad = silhouette_samples(&x, &[0, 1, 0, 1]);
        assert!(bad.iter().all(|&v| v < 0.0), "{bad:?}");
    }
}
