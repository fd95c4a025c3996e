//! Timing of `cluster` (k = auto over 2..=8) and `fleet` on synthetic PD
//! populations of growing size: `cargo run --release -p collic-cluster --example cluster_bench`.

use std::time::Instant;

use collic_cluster::{
    adjusted_rand_index, cluster, fleet, Config, Dataset, Method, Parameter, Point,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    let params = vec![
        Parameter::new("k_p", "1", 0.0, 5.0),
        Parameter::new("k_d", "s", 0.0, 2.0),
        Parameter::new("tau", "s", 0.0, 0.3),
    ];
    let centres = [
        [0.2, 0.1, 0.3],
        [0.6, 0.2, 0.5],
        [0.4, 0.7, 0.2],
        [0.8, 0.6, 0.8],
    ];
    for n in [120usize, 500, 2000] {
        let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
        let mut truth = Vec::new();
        let points: Vec<Point> = (0..n)
            .map(|i| {
                let g = i % centres.len();
                truth.push(g);
                let values = (0..3)
                    .map(|j| {
                        let z: f64 = (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0;
                        let u = (centres[g][j] + 0.03 * z).clamp(0.0, 1.0);
                        params[j].lo + u * (params[j].hi - params[j].lo)
                    })
                    .collect();
                Point::new(format!("{i:06}"), None, values)
            })
            .collect();
        let data = Dataset::new("pd", "m", "1", params.clone(), points);
        for method in [Method::Kmeans, Method::Gmm] {
            let t = Instant::now();
            let r = cluster(
                &data,
                &Config {
                    method,
                    ..Config::default()
                },
            )
            .expect("cluster");
            let dt = t.elapsed().as_secs_f64();
            let ari = adjusted_rand_index(&truth, &r.labels());
            let t = Instant::now();
            let f = fleet(&r, 100_000, 1).expect("fleet");
            let df = t.elapsed().as_secs_f64();
            println!(
                "n = {n:5} {:6}: k = {} ARI {ari:.3} silhouette {:.3}  cluster {dt:.3} s, fleet of {} {df:.3} s",
                method.as_str(),
                r.k,
                r.silhouette,
                f.len()
            );
        }
    }
}
